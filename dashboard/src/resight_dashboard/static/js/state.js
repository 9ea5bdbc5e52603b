// What the page knows: the latest of every topic (see topics.js), the map, the trajectories, and the
// camera figures by stream. One object, S, shared by the modules.

export const S = {
  meta: { drones: [], rovers: [], panels: {}, deck_size_m: 0.3 },
  telemetry: {},           // topic -> data
  trajectories: {},        // name -> [[x, y], ...]
  map: null,               // {xy: Float32Array, rgb: Uint8Array, count, map_version}
  mapDirty: true,
  frames: {},              // stream -> count
  seen: new Set(),         // panels that received data
};

export const figs = {};   // stream -> <figure>

export function noData(panel) {
  const key = S.meta.panels[panel];
  return key ? `no data on ${key} yet` : "no data yet";
}
export function markSeen(panel) {
  S.seen.add(panel);
}
