#!/usr/bin/env node
/**
 * Decodes every message of a ptbd MCAP recording with Foxglove's own libraries, the way
 * Foxglove opens a file (issue #5: schemas in an encoding Foxglove opens natively).
 *
 * - the file: `@mcap/core`'s indexed reader, zstd chunks through `@foxglove/wasm-zstd`,
 *   CRCs checked, message counts checked against the summary's statistics;
 * - every message through the decoder of its channel's schema (`decode.mjs`).
 *
 * Usage: `node check.mjs RECORDING.mcap`. Prints one JSON object on stdout, keyed by topic:
 * `{schema, schema_encoding, encoding, count, first, last}` with the first and last decoded
 * message (uint64/int64 as exact JSON integers). Any failure: a `foxglove-check: ...` line on
 * stderr and exit status 1.
 */

import { readFileSync } from "node:fs";

import { McapIndexedReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";

import { decoder, toJson } from "./decode.mjs";

/** Stops with a clear message. */
function fail(message) {
  process.stderr.write(`foxglove-check: ${message}\n`);
  process.exit(1);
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
      if (schema === undefined) {
        throw new Error("channel has no schema");
      }
      const text = new TextDecoder().decode(schema.data);
      decode = decoder(schema.name, schema.encoding, text, channel.messageEncoding);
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
