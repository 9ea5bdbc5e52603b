#!/bin/sh
# deploy/slim-venv.sh VENV: take out of a service's venv what no service loads at run time (the images'
# last step before their venv is copied into the runtime stage; deploy/Dockerfile).
# - every package's `tests` folders and typing stubs (*.pyi): never imported by a running service;
# - Open3D's GUI resources (fonts, materials, IBL maps), its TensorFlow / PyTorch ops, its ML and
#   examples folders: the simulator uses its ray caster (open3d.t.geometry.RaycastingScene) only;
# - the JavaScript (and source maps) of Dash and plotly.js and plotly's sample datasets: Open3D's
#   import loads their Python modules (its draw_plotly), nothing ever serves or writes a page.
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
echo "slim-venv: $venv $before MB -> $(du -sm "$venv" | cut -f1) MB" >&2
