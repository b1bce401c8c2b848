// Validate a glTF 2.0 asset (.glb or .gltf) with the Khronos glTF-Validator and print its JSON
// report on stdout. Usage: node tools/gltf/validate.mjs scene.glb
// External resources (buffers, images by relative URI) are read from the asset's folder.
// Exit status: 0 when the report was printed (read issues.numErrors for the verdict), 2 on a
// usage or read error, 1 when the validator could not parse the asset at all.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const file = process.argv[2];
if (!file) {
  console.error("usage: node validate.mjs ASSET.glb");
  process.exit(2);
}
let bytes;
try {
  bytes = new Uint8Array(await readFile(file));
} catch (err) {
  console.error(`cannot read ${file}: ${err.message}`);
  process.exit(2);
}
try {
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 0, // report every issue
    writeTimestamp: false,
    externalResourceFunction: (uri) =>
      readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))).then(
        (data) => new Uint8Array(data),
      ),
  });
  process.stdout.write(JSON.stringify(report, null, 2) + "\n");
} catch (err) {
  console.error(`glTF-Validator failed on ${file}: ${err}`);
  process.exit(1);
}
