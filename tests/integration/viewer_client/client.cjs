// A viewer as Lichtblick and Foxglove Studio 1.x are one: @foxglove/ws-protocol's FoxgloveClient over the
// subprotocol foxglove.websocket.v1 (only that one is offered), driven line by line from the Python test.
//
//   node client.cjs ws://127.0.0.1:PORT
//
// It subscribes to every channel the server advertises and decodes every message from the advertised schema
// alone: protobuf through protobufjs from the channel's FileDescriptorSet, json checked against the channel's
// JSON Schema (the subset the viewers' parser takes: type, properties, required, items, enum, const).
// Commands on stdin, one JSON object a line:
//   {"op": "call", "service": NAME, "request": OBJ | "raw": TEXT, "id": N}   a service call (json encoding)
//   {"op": "get", "id": ID}                 getParameters (all)
//   {"op": "set", "name": N, "value": V, "id": ID}                          setParameters
//   {"op": "subscribeParameters", "names": [...]}
//   {"op": "report"}                        what was received so far, per topic, and the decoded records
//   {"op": "close"}
// Events on stdout, one JSON object a line: {"ev": "open" | "serverInfo" | "advertise" | "services" |
// "status" | "parameters" | "response" | "failure" | "error" | "report" | "closed", ...}.
"use strict";

const readline = require("node:readline");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const WebSocket = require("ws");

const url = process.argv[2];
const emit = (ev) => process.stdout.write(JSON.stringify(ev) + "\n");
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const textDecoder = new TextDecoder();

const channels = new Map(); // channel id -> {topic, decode}
const bySubscription = new Map(); // subscription id -> channel id
const services = new Map(); // name -> service id
const calls = new Map(); // call id -> service name
const stats = new Map(); // topic -> {messages, decoded, errors, bytes, times [s], firstError}
const records = { corridor: [], telemetry: [], path: [], obstacles: [] }; // per message, in arrival order

function protobufDecoder(channel) {
  const bytes = Buffer.from(channel.schema, "base64");
  const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(bytes));
  const type = root.lookupType(channel.schemaName);
  return (data) => type.toObject(type.decode(data), { longs: Number, enums: String, defaults: true });
}

// The JSON Schema subset the viewers' parser takes; throws naming the first field that does not match.
function check(value, schema, path) {
  if (schema.const !== undefined && value !== schema.const) throw new Error(`${path}: not ${schema.const}`);
  if (schema.oneOf && !schema.oneOf.some((alt) => alt.const === value)) throw new Error(`${path}: in no oneOf`);
  if (schema.enum && !schema.enum.includes(value)) throw new Error(`${path}: ${value} not in enum`);
  const kinds = { object: (v) => v !== null && typeof v === "object" && !Array.isArray(v), array: Array.isArray,
    string: (v) => typeof v === "string", boolean: (v) => typeof v === "boolean",
    number: (v) => typeof v === "number", integer: Number.isInteger };
  if (schema.type && !kinds[schema.type](value)) throw new Error(`${path}: not ${schema.type}`);
  if (schema.type === "object") {
    for (const key of schema.required ?? []) if (!(key in value)) throw new Error(`${path}.${key}: missing`);
    for (const [key, sub] of Object.entries(value)) {
      if (!schema.properties || !(key in schema.properties)) throw new Error(`${path}.${key}: not in the schema`);
      check(sub, schema.properties[key], `${path}.${key}`);
    }
  }
  if (schema.type === "array") value.forEach((v, i) => check(v, schema.items ?? {}, `${path}[${i}]`));
}

function jsonDecoder(channel) {
  const schema = JSON.parse(channel.schema);
  return (data) => {
    const value = JSON.parse(textDecoder.decode(data));
    check(value, schema, channel.topic);
    return value;
  };
}

function metadata(update) {
  const entity = update.entities?.[0];
  return Object.fromEntries((entity?.metadata ?? []).map(({ key, value }) => [key, value]));
}

function keep(topic, msg, t) {
  const what = topic.split("/").pop();
  if (what === "corridor") records.corridor.push({ t, ...metadata(msg) });
  else if (what === "path") records.path.push({ t, ...metadata(msg) });
  else if (what === "obstacles") records.obstacles.push({ t, entities: msg.entities.length });
  else if (what === "telemetry") {
    const { cycle, policy, governor, epoch, status, fallback } = msg;
    records.telemetry.push({ t, cycle, policy, governor, epoch, status, fallback });
  }
}

client.on("open", () => emit({ ev: "open", protocol: ws.protocol }));
client.on("error", (err) => emit({ ev: "error", message: String(err?.message ?? err) }));
client.on("close", () => { emit({ ev: "closed" }); process.exit(0); });
client.on("serverInfo", (info) => emit({ ev: "serverInfo", capabilities: info.capabilities,
  supportedEncodings: info.supportedEncodings ?? [] }));
client.on("status", (s) => emit({ ev: "status", level: s.level, message: s.message }));
client.on("advertise", (advertised) => {
  for (const ch of advertised) {
    let decode;
    try {
      decode = ch.encoding === "protobuf" ? protobufDecoder(ch) : ch.encoding === "json" ? jsonDecoder(ch) : null;
      if (decode === null) throw new Error(`encoding ${ch.encoding} is not decodable`);
    } catch (err) {
      emit({ ev: "error", message: `${ch.topic}: schema: ${err.message}` });
      continue;
    }
    channels.set(ch.id, { topic: ch.topic, decode });
    stats.set(ch.topic, { messages: 0, decoded: 0, errors: 0, bytes: 0, times: [], firstError: null });
    bySubscription.set(client.subscribe(ch.id), ch.id);
  }
  emit({ ev: "advertise", topics: advertised.map((ch) => ch.topic) });
});
client.on("message", ({ subscriptionId, data }) => {
  const ch = channels.get(bySubscription.get(subscriptionId));
  const s = stats.get(ch.topic);
  const t = Date.now();
  s.messages += 1;
  s.bytes += data.byteLength;
  s.times.push(t / 1e3);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  try {
    keep(ch.topic, ch.decode(bytes), t);
    s.decoded += 1;
  } catch (err) {
    s.errors += 1;
    s.firstError ??= err.message;
  }
});
client.on("advertiseServices", (advertised) => {
  for (const svc of advertised) services.set(svc.name, svc.id);
  emit({ ev: "services", services: advertised.map((svc) => ({ name: svc.name, request: svc.request ?? null,
    response: svc.response ?? null })) });
});
client.on("parameterValues", ({ parameters, id }) => emit({ ev: "parameters", id: id ?? null, parameters }));
client.on("serviceCallResponse", (r) => {
  const text = textDecoder.decode(new Uint8Array(r.data.buffer, r.data.byteOffset, r.data.byteLength));
  let data;
  try { data = JSON.parse(text); } catch { data = { unparsed: text }; }
  emit({ ev: "response", call: r.callId, service: calls.get(r.callId), encoding: r.encoding, data, t: Date.now() });
});
client.on("serviceCallFailure", (f) => emit({ ev: "failure", call: f.callId, message: f.message }));

const commands = {
  call({ service, request, raw, id }) {
    const serviceId = services.get(service);
    if (serviceId === undefined) return emit({ ev: "error", message: `no service ${service} advertised` });
    calls.set(id, service);
    const bytes = new TextEncoder().encode(raw ?? JSON.stringify(request));
    client.sendServiceCallRequest({ serviceId, callId: id, encoding: "json", data: new DataView(bytes.buffer) });
  },
  get({ id }) { client.getParameters([], id); },
  set({ name, value, id }) { client.setParameters([{ name, value }], id); },
  subscribeParameters({ names }) { client.subscribeParameterUpdates(names); },
  report() { emit({ ev: "report", topics: Object.fromEntries(stats), records }); },
  close() { client.close(); },
};

let pending = []; // commands read before the connection opened, run once it has
client.on("open", () => { pending.forEach((cmd) => commands[cmd.op](cmd)); pending = null; });
readline.createInterface({ input: process.stdin }).on("line", (line) => {
  if (!line.trim()) return;
  const cmd = JSON.parse(line);
  if (pending === null) commands[cmd.op](cmd);
  else pending.push(cmd);
});
