/**
 * Decoders of ptbd's topics as Foxglove builds them, shared by `check.mjs` (a recording) and
 * `live.mjs` (the live view of `ptbd serve`):
 * - `omgidl` schemas with `cdr` messages: `parseIDL(schema text)` from
 *   `@foxglove/omgidl-parser`, then `new MessageReader(schema name, definitions)` from
 *   `@foxglove/omgidl-serialization` and `readMessage` on every message;
 * - `jsonschema` schemas with `json` messages: `JSON.parse` on every message, the schema's
 *   `required` keys present and each declared property of its declared JSON type.
 */

import { parseIDL } from "@foxglove/omgidl-parser";
import { MessageReader } from "@foxglove/omgidl-serialization";

/** JSON text of a decoded value; bigints as exact integers, typed arrays as arrays. */
export function toJson(value) {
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

/**
 * The decoder of a channel, built from its schema (name, encoding, text) and message encoding
 * as Foxglove builds it.
 */
export function decoder(schemaName, schemaEncoding, text, messageEncoding) {
  const kind = `${schemaEncoding}/${messageEncoding}`;
  if (kind === "omgidl/cdr") {
    const reader = new MessageReader(schemaName, parseIdlText(text));
    return (bytes) => reader.readMessage(bytes);
  }
  if (kind === "jsonschema/json") {
    return jsonDecoder(text);
  }
  throw new Error(`schema/message encoding ${kind} is not checked by this tool`);
}

