// Validate glTF / GLB files with the Khronos glTF validator and print one JSON report per file.
// Usage: node validate_gltf.js FILE [FILE ...]
// Output: a JSON list of {file, numErrors, numWarnings, numInfos, numHints, messages}; exit 0 when
// every file was read (whatever its issues), 2 when a file could not be read or parsed at all.
"use strict";
const fs = require("fs");
const validator = require("gltf-validator");

async function main(files) {
  const out = [];
  let failed = false;
  for (const file of files) {
    let bytes;
    try {
      bytes = new Uint8Array(fs.readFileSync(file));
    } catch (err) {
      out.push({ file, error: String(err) });
      failed = true;
      continue;
    }
    try {
      // Embedded resources only: an external uri is an issue, not a fetch.
      const report = await validator.validateBytes(bytes, { uri: file, maxIssues: 200 });
      const i = report.issues;
      out.push({ file, numErrors: i.numErrors, numWarnings: i.numWarnings, numInfos: i.numInfos,
                 numHints: i.numHints, messages: i.messages, info: report.info });
    } catch (err) {
      out.push({ file, error: String(err) });
      failed = true;
    }
  }
  process.stdout.write(JSON.stringify(out, null, 1) + "\n");
  process.exit(failed ? 2 : 0);
}

if (process.argv.length < 3) {
  process.stderr.write("usage: node validate_gltf.js FILE [FILE ...]\n");
  process.exit(2);
}
main(process.argv.slice(2));
