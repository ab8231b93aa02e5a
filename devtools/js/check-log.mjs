// What a Foxglove/Lichtblick user's tools see in one cranegw MCAP file, printed as JSON:
// every message read by @mcap/core's indexed reader (the one those viewers seek with), each validated by
// Ajv in strict mode against its channel's JSON schema, or decoded by protobufjs from the FileDescriptorSet
// its protobuf channel carries (as the viewers do, through @mcap/support). A channel whose schema is one of
// Foxglove's well-known messages (foxglove.SceneUpdate, foxglove.Log) is validated as well against the official
// JSON schema of @foxglove/schemas: `official` counts its messages and those it refused.
// Usage: node check-log.mjs FILE.mcap
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import Ajv from "ajv";

const foxglove = createRequire(import.meta.url)("@foxglove/schemas/jsonschema");

const path = process.argv[2];
const handle = await open(path, "r");
const { size } = await handle.stat();
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, buffer.length, Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
const ajv = new Ajv({ strict: true, allErrors: false });
const validators = new Map();
for (const channel of reader.channelsById.values()) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (channel.messageEncoding === "protobuf" && schema.encoding === "protobuf") {
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    // a block's columns run in step: as many frames as its messages count
    const validate = (data) => {
      const message = type.decode(data);
      const frames = message.frame_count.reduce((sum, n) => sum + n, 0);
      validate.errors = frames === message.id.length ? null : [`${frames} frames counted, ${message.id.length} ids`];
      return validate.errors === null;
    };
    const fields = Object.fromEntries(type.fieldsArray.map((field) => [field.name, field.type]));
    validators.set(channel.id, { topic: channel.topic, validate, fields, raw: true, decode: (d) => type.decode(d) });
  } else {
    const text = new TextDecoder().decode(schema.data);
    const name = schema.name.startsWith("foxglove.") ? schema.name.slice("foxglove.".length) : undefined;
    const official = name !== undefined && foxglove[name] !== undefined ? ajv.compile(foxglove[name]) : undefined;
    validators.set(channel.id, { topic: channel.topic, validate: ajv.compile(JSON.parse(text)), official });
  }
}
const topics = {};
const errors = [];
let previous = -1n;
let outOfOrder = 0;
for await (const message of reader.readMessages()) {
  const { topic, validate, fields, raw, official } = validators.get(message.channelId);
  const counts = (topics[topic] ??= fields ? { read: 0, invalid: 0, fields } : { read: 0, invalid: 0 });
  if (official) counts.official ??= { read: 0, invalid: 0 };
  counts.read += 1;
  if (message.logTime < previous) outOfOrder += 1;
  previous = message.logTime;
  if (raw) {
    const block = validators.get(message.channelId).decode(message.data);
    counts.messages = (counts.messages ?? 0) + block.frame_count.length;
    counts.frames = (counts.frames ?? 0) + block.id.length;
  }
  const value = raw ? message.data : JSON.parse(new TextDecoder().decode(message.data));
  if (!validate(value)) {
    counts.invalid += 1;
    if (errors.length < 5) errors.push(`${topic}: ${raw ? validate.errors.join("; ") : ajv.errorsText(validate.errors)}`);
  }
  if (official) {
    counts.official.read += 1;
    if (!official(value)) {
      counts.official.invalid += 1;
      if (errors.length < 5) errors.push(`${topic} (@foxglove/schemas): ${ajv.errorsText(official.errors)}`);
    }
  }
}
await handle.close();
const stats = reader.statistics;
console.log(JSON.stringify({
  topics,
  errors,
  outOfOrder,
  chunks: reader.chunkIndexes.length,
  statistics: stats && { messageCount: Number(stats.messageCount), chunkCount: stats.chunkCount },
}));
