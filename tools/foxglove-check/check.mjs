#!/usr/bin/env node
/**
 * Decodes every message of a ptbd MCAP recording with Foxglove's own libraries, the way
 * Foxglove opens a file (issue #5: schemas in an encoding Foxglove opens natively).
 *
 * - the file: `@mcap/core`'s indexed reader, zstd chunks through `@foxglove/wasm-zstd`,
 *   CRCs checked, message counts checked against the summary's statistics;
 * - `omgidl` schemas with `cdr` messages: `parseIDL(schema text)` from
 *   `@foxglove/omgidl-parser`, then `new MessageReader(schema name, definitions)` from
 *   `@foxglove/omgidl-serialization` and `readMessage` on every message;
 * - `jsonschema` schemas with `json` messages: `JSON.parse` on every message, the schema's
 *   `required` keys present and each declared property of its declared JSON type.
 *
 * Usage: `node check.mjs RECORDING.mcap`. Prints one JSON object on stdout, keyed by topic:
 * `{schema, schema_encoding, encoding, count, first, last}` with the first and last decoded
 * message (uint64/int64 as exact JSON integers). Any failure: a `foxglove-check: ...` line on
 * stderr and exit status 1.
 */

import { readFileSync } from "node:fs";

import { McapIndexedReader } from "@mcap/core";
import { parseIDL } from "@foxglove/omgidl-parser";
import { MessageReader } from "@foxglove/omgidl-serialization";
import zstd from "@foxglove/wasm-zstd";

/** Stops with a clear message. */
function fail(message) {
  process.stderr.write(`foxglove-check: ${message}\n`);
  process.exit(1);
}

/** JSON text of a decoded value; bigints as exact integers, typed arrays as arrays. */
function toJson(value) {
  if (typeof value === "bigint") {
    return value.toString();
  }
  if (ArrayBuffer.isView(value)) {
    return toJson(Array.from(value));
  }
  if (Array.isArray(value)) {
    return `[${value.map(toJson).join(",")}]`;
  }
  if (value !== null && typeof value === "object") {
    const members = Object.entries(value).map(([k, v]) => `${JSON.stringify(k)}:${toJson(v)}`);
    return `{${members.join(",")}}`;
  }
  return JSON.stringify(value) ?? "null";
}

/** The JSON Schema type names a parsed JSON value satisfies. */
function jsonTypes(value) {
  if (value === null) return ["null"];
  if (Array.isArray(value)) return ["array"];
  if (Number.isInteger(value)) return ["number", "integer"];
  return [typeof value];
}

/** A decoder for a `jsonschema` channel: parses and checks required keys and property types. */
function jsonDecoder(schemaText) {
  const schema = JSON.parse(schemaText);
  const required = schema.required ?? [];
  const properties = schema.properties ?? {};
  return (bytes) => {
    const message = JSON.parse(new TextDecoder().decode(bytes));
    for (const key of required) {
      if (!(key in message)) throw new Error(`required key \`${key}\` missing`);
    }
    for (const [key, { type }] of Object.entries(properties)) {
      if (key in message && type !== undefined && !jsonTypes(message[key]).includes(type)) {
        throw new Error(`\`${key}\` is not of type ${type}: ${JSON.stringify(message[key])}`);
      }
    }
    return message;
  };
}

/**
 * `parseIDL`, with a syntax error cut to its first lines (the parser appends its grammar
 * state) plus the schema line it points at.
 */
function parseIdlText(text) {
  try {
    return parseIDL(text);
  } catch (e) {
    const lines = e.message.split("\n");
    const unexpected = lines.find((l) => l.startsWith("Unexpected"))?.split(" Instead")[0];
    const at = /line (\d+) col (\d+)/.exec(lines[0]);
    const source = at ? ` [schema line ${at[1]}: \`${text.split("\n")[at[1] - 1]?.trim()}\`]` : "";
    throw new Error(unexpected ? `${lines[0]} ${unexpected}${source}` : e.message);
  }
}

/** The decoder of a channel, built from its schema as Foxglove builds it. */
function decoderFor(channel, schema) {
  if (schema === undefined) {
    throw new Error("channel has no schema");
  }
  const text = new TextDecoder().decode(schema.data);
  const kind = `${schema.encoding}/${channel.messageEncoding}`;
  if (kind === "omgidl/cdr") {
    const reader = new MessageReader(schema.name, parseIdlText(text));
    return (bytes) => reader.readMessage(bytes);
  }
  if (kind === "jsonschema/json") {
    return jsonDecoder(text);
  }
  throw new Error(`schema/message encoding ${kind} is not checked by this tool`);
}

async function main() {
  if (process.argv.length !== 3) {
    fail("usage: node check.mjs RECORDING.mcap");
  }
  const path = process.argv[2];
  let bytes;
  try {
    bytes = readFileSync(path);
  } catch (e) {
    fail(`cannot read ${path}: ${e.message}`);
  }
  await zstd.isLoaded;
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
  };
  let reader;
  try {
    reader = await McapIndexedReader.Initialize({
      readable,
      decompressHandlers: { zstd: (data, size) => zstd.decompress(data, Number(size)) },
    });
  } catch (e) {
    fail(`${path} is not a readable indexed MCAP file: ${e.message}`);
  }
  const topics = new Map();
  for (const channel of reader.channelsById.values()) {
    const schema = reader.schemasById.get(channel.schemaId);
    let decode;
    try {
      decode = decoderFor(channel, schema);
    } catch (e) {
      const what = `schema ${schema?.name} (${schema?.encoding})`;
      fail(`topic ${channel.topic}: ${what} rejected: ${e.message}`);
    }
    topics.set(channel.id, {
      topic: channel.topic,
      decode,
      out: {
        schema: schema.name,
        schema_encoding: schema.encoding,
        encoding: channel.messageEncoding,
        count: 0,
        first: null,
        last: null,
      },
    });
  }
  try {
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      const entry = topics.get(message.channelId);
      let decoded;
      try {
        decoded = entry.decode(message.data);
      } catch (e) {
        fail(`topic ${entry.topic}: message ${entry.out.count} does not decode: ${e.message}`);
      }
      entry.out.first ??= decoded;
      entry.out.last = decoded;
      entry.out.count += 1;
    }
  } catch (e) {
    fail(`reading the messages of ${path}: ${e.message}`);
  }
  const counts = reader.statistics?.channelMessageCounts;
  if (counts === undefined) {
    fail(`${path} has no statistics record`);
  }
  for (const [id, { topic, out }] of topics) {
    const expected = counts.get(id) ?? 0n;
    if (BigInt(out.count) !== expected) {
      fail(`topic ${topic}: ${out.count} messages decoded, statistics say ${expected}`);
    }
  }
  const result = Object.fromEntries([...topics.values()].map(({ topic, out }) => [topic, out]));
  process.stdout.write(`${toJson(result)}\n`);
}

await main();
