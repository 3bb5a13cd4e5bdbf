// Validate glTF/glb files with the Khronos glTF-Validator (npm install -g gltf-validator).
// Usage: NODE_PATH="$(npm root -g)" node scripts/validate_gltf.js FILE...
// Prints one JSON report per file (the validator's "issues" summary and messages).
const fs = require("fs");
const validator = require("gltf-validator");

async function main() {
  for (const file of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      maxIssues: 100,
    });
    console.log(JSON.stringify({ file, issues: report.issues }));
  }
}

main().catch((err) => {
  console.error(err);
  process.exit(1);
});
