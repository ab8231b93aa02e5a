// The official JSON schema of one of Foxglove's well-known messages, from @foxglove/schemas, printed as JSON.
// Usage: node foxglove-schema.mjs foxglove.SceneUpdate
import { createRequire } from "node:module";

const schemas = createRequire(import.meta.url)("@foxglove/schemas/jsonschema");
const name = process.argv[2] ?? "";
const schema = name.startsWith("foxglove.") ? schemas[name.slice("foxglove.".length)] : undefined;
if (schema === undefined) {
  console.error(`no JSON schema named ${JSON.stringify(name)} in @foxglove/schemas`);
  process.exit(2);
}
console.log(JSON.stringify(schema));
