// Validates glTF / GLB files with the Khronos glTF-Validator.
//
//   node tools/gltf-validator/validate.mjs FILE...
//
// Prints one summary line per file (error, warning, info and hint counts), then the
// messages of every error and warning, and the codes of infos and hints. Exits 1 if any
// file has an error or a warning or cannot be read, 2 on bad usage.
//
// Install the validator first: npm ci --prefix tools/gltf-validator

import { readFile } from 'node:fs/promises';
import { basename } from 'node:path';
import { validateBytes, version } from 'gltf-validator';

const SEVERITY = ['error', 'warning', 'info', 'hint'];

function describe(message) {
  const where = message.pointer ? ` at ${message.pointer}` : '';
  return `${SEVERITY[message.severity] ?? 'issue'} ${message.code}${where}: ${message.message}`;
}

async function validateFile(path) {
  let bytes;
  try {
    bytes = await readFile(path);
  } catch (error) {
    console.log(`${path}: cannot read: ${error.message}`);
    return false;
  }
  let report;
  try {
    report = await validateBytes(new Uint8Array(bytes), {
      uri: basename(path),
      maxIssues: 0, // no limit
    });
  } catch (error) {
    console.log(`${path}: the validator refused the file: ${error}`);
    return false;
  }
  const issues = report.issues;
  console.log(
    `${path}: ${issues.numErrors} errors, ${issues.numWarnings} warnings, ` +
      `${issues.numInfos} infos, ${issues.numHints} hints`,
  );
  for (const message of issues.messages) {
    if (message.severity <= 1) {
      console.log(`  ${describe(message)}`);
    }
  }
  const others = new Map();
  for (const message of issues.messages) {
    if (message.severity > 1) {
      const key = `${SEVERITY[message.severity]} ${message.code}: ${message.message}`;
      others.set(key, (others.get(key) ?? 0) + 1);
    }
  }
  for (const [key, count] of others) {
    console.log(`  ${key}${count > 1 ? ` (×${count})` : ''}`);
  }
  return issues.numErrors === 0 && issues.numWarnings === 0;
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node tools/gltf-validator/validate.mjs FILE...');
  process.exit(2);
}
console.log(`glTF-Validator ${version()}`);
let ok = true;
for (const file of files) {
  ok = (await validateFile(file)) && ok;
}
process.exit(ok ? 0 : 1);
