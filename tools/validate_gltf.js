// Validate a glTF/GLB file with the Khronos glTF Validator (npm package gltf-validator) and print
// its report as JSON on stdout. Usage: node tools/validate_gltf.js FILE.glb
// The package is looked for in .node/node_modules (make gltf-validator installs it there), then
// on node's usual paths.
"use strict";
const fs = require("fs");
const path = require("path");

function validator() {
  const local = path.join(__dirname, "..", ".node", "node_modules", "gltf-validator");
  try {
    return require(local);
  } catch (error) {
    return require("gltf-validator");
  }
}

const file = process.argv[2];
if (!file) {
  console.error("usage: node tools/validate_gltf.js FILE.glb|FILE.gltf");
  process.exit(2);
}
const bytes = new Uint8Array(fs.readFileSync(file));
validator()
  .validateBytes(bytes, { uri: path.basename(file), maxIssues: 1000 })
  .then((report) => console.log(JSON.stringify(report)))
  .catch((error) => {
    console.error(String(error));
    process.exit(1);
  });
