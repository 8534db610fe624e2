// Validate GLB files with the Khronos glTF 2.0 validator; print one JSON report per file.
// Usage: node validate.mjs FILE.glb...   Exit code 1 when any file has errors.
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

let failed = false;
const reports = [];
for (const path of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(path));
  const report = await validator.validateBytes(data, { maxIssues: 100 });
  reports.push({ path, issues: report.issues });
  if (report.issues.numErrors > 0) failed = true;
}
console.log(JSON.stringify(reports));
process.exit(failed ? 1 : 0);
