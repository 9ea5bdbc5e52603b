// resight operator page (ES modules, no build step): the live stream (stream.js, its topics in
// topics.js) feeds the panels (panels.js), the cameras (images.js) and the map (map.js); the controls
// (controls.js) are REST calls with the bearer token.
import "./controls.js";
import { layout } from "./layout.js";
import { startMap } from "./map.js";
import { refreshRecordings } from "./recordings.js";
import { connect } from "./stream.js";

layout();
startMap();
connect();
refreshRecordings();
setInterval(refreshRecordings, 5000);
