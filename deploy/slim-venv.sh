#!/bin/sh
# deploy/slim-venv.sh VENV: take out of a service's venv what no service loads at run time (the images'
# last step before their venv is copied into the runtime stage; deploy/Dockerfile).
# - every package's `tests` folders and typing stubs (*.pyi): never imported by a running service;
# - Open3D's GUI resources (fonts, materials, IBL maps), its TensorFlow / PyTorch ops, its ML and
#   examples folders: the simulator uses its ray caster (open3d.t.geometry.RaycastingScene) only;
# - the JavaScript (and source maps) of Dash and plotly.js and plotly's sample datasets: Open3D's
#   import loads their Python modules (its draw_plotly), nothing ever serves or writes a page;
# - the symbol tables (.symtab, debugging sections) of the shared objects that still have them: llvmlite's
#   LLVM, zenoh's and the Foxglove SDK's Rust libraries, PyAV's, Pillow's and NumPy's extension modules.
#   `strip --strip-unneeded` keeps every dynamic symbol the loader resolves; the libraries auditwheel
#   bundled (the *.libs folders, their paths patched by patchelf) are left as they are, already stripped.
set -eu
venv=${1:?usage: slim-venv.sh VENV}
sp=$(echo "$venv"/lib/python3.*/site-packages)
[ -d "$sp" ] || { echo "slim-venv: no site-packages under $venv" >&2; exit 1; }
before=$(du -sm "$venv" | cut -f1)
find "$sp" -mindepth 2 -type d -name tests -prune -exec rm -rf {} +
find "$sp" -name '*.pyi' -delete
if [ -d "$sp/open3d" ]; then
  rm -rf "$sp/open3d/resources" "$sp/open3d/_ml3d" "$sp/open3d/examples"
  rm -f "$sp"/open3d/open3d_tf_ops.so "$sp"/open3d/open3d_torch_ops.so
fi
[ -d "$sp/dash" ] && find "$sp/dash" \( -name '*.js' -o -name '*.map' \) -delete
rm -rf "$sp/plotly/package_data/datasets" "$sp/plotly/package_data/plotly.min.js"
# A library patchelf rewrote (numba's omppool and tbbpool: LOAD segments appended) can come out of strip
# with a segment whose file offset and address disagree modulo the page, which the loader refuses ("ELF
# load command address/offset not page-aligned": numba then finds no threading layer): such a result is
# thrown away and the library kept as it was.
aligned() {
  readelf -lW "$1" | awk '$1 == "LOAD" {print $2, $3}' | while read -r off addr; do
    [ $(( (addr - off) % 4096 )) -eq 0 ] || return 1
  done
}
if command -v strip >/dev/null; then
  find "$sp" -path '*.libs' -prune -o \( -name '*.so' -o -name '*.so.*' \) -type f -print | while read -r so; do
    readelf -S "$so" 2>/dev/null | grep -q '\.symtab' || continue
    strip --strip-unneeded -o "$so.stripped" "$so"
    if aligned "$so.stripped"; then
      chmod --reference="$so" "$so.stripped" && mv "$so.stripped" "$so"
    else
      echo "slim-venv: kept $so unstripped (strip misaligns its segments)" >&2
      rm -f "$so.stripped"
    fi
  done
fi
echo "slim-venv: $venv $before MB -> $(du -sm "$venv" | cut -f1) MB" >&2
