#!/usr/bin/env node
/**
 * A Foxglove WebSocket client (subprotocol `foxglove.sdk.v1`, inline schemas; the `ws` package) for the
 * live view of `ptbd serve`: it subscribes to every channel the server advertises and decodes
 * every message it receives with Foxglove's own decoders (`decode.mjs`), the way the Foxglove
 * app does.
 *
 * Usage: `node live.mjs ws://HOST:PORT`. Once subscribed to every advertised channel it prints
 * `{"subscribed": N}` on stdout; when its stdin ends it prints one JSON object keyed by topic,
 * `{schema, schema_encoding, encoding, count, first, last}` (as `check.mjs`), and exits. Any
 * failure (no connection, a channel whose schema does not parse, a message that does not
 * decode): a `foxglove-live: ...` line on stderr and exit status 1.
 */

import WebSocket from "ws";

import { decoder, toJson } from "./decode.mjs";

/** Opcode of a server's binary `Message Data`. */
const MESSAGE_DATA = 0x01;

function fail(message) {
  process.stderr.write(`foxglove-live: ${message}\n`);
  process.exit(1);
}

function main() {
  if (process.argv.length !== 3) {
    fail("usage: node live.mjs ws://HOST:PORT");
  }
  const url = process.argv[2];
  const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
  /** Per subscription id: the channel's topic, its decoder and what arrived. */
  const subscriptions = new Map();
  let nextId = 1;
  ws.on("error", (e) => fail(`${url}: ${e.message}`));
  ws.on("close", (code) => {
    if (!process.stdin.readableEnded) fail(`${url} closed the connection (${code})`);
  });
  ws.on("message", (data, isBinary) => {
    if (!isBinary) {
      const message = JSON.parse(data.toString());
      if (message.op !== "advertise") return;
      const subscribe = [];
      for (const c of message.channels) {
        let decode;
        try {
          decode = decoder(c.schemaName, c.schemaEncoding, c.schema, c.encoding);
        } catch (e) {
          fail(`topic ${c.topic}: schema ${c.schemaName} (${c.schemaEncoding}) rejected: ${e.message}`);
        }
        const id = nextId++;
        subscriptions.set(id, {
          topic: c.topic,
          decode,
          out: {
            schema: c.schemaName,
            schema_encoding: c.schemaEncoding,
            encoding: c.encoding,
            count: 0,
            first: null,
            last: null,
          },
        });
        subscribe.push({ id, channelId: c.id });
      }
      ws.send(JSON.stringify({ op: "subscribe", subscriptions: subscribe }));
      process.stdout.write(`${JSON.stringify({ subscribed: subscriptions.size })}\n`);
      return;
    }
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    if (bytes[0] !== MESSAGE_DATA) return;
    const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    const entry = subscriptions.get(view.getUint32(1, true));
    if (entry === undefined) fail(`a message for subscription ${view.getUint32(1, true)}, never made`);
    let decoded;
    try {
      decoded = entry.decode(bytes.subarray(1 + 4 + 8));
    } catch (e) {
      fail(`topic ${entry.topic}: message ${entry.out.count} does not decode: ${e.message}`);
    }
    entry.out.first ??= decoded;
    entry.out.last = decoded;
    entry.out.count += 1;
  });
  process.stdin.resume();
  process.stdin.on("end", () => {
    const result = Object.fromEntries([...subscriptions.values()].map(({ topic, out }) => [topic, out]));
    process.stdout.write(`${toJson(result)}\n`);
    ws.close();
    process.exit(0);
  });
}

main();
