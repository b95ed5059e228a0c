// Checks contour-web's Foxglove endpoint with the protocol's published client library: it
// connects with the foxglove.websocket.v1 subprotocol, expects serverInfo and the advertised
// channels with protobuf schemas, subscribes to each, and decodes a message of every channel
// with the schema the server advertised (protobufjs from the FileDescriptorSet).
// Usage: node foxglove_client.mjs ws://127.0.0.1:PORT   (exit 0 when every check passed)

import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const url = process.argv[2];
if (!url) {
  console.error("usage: node foxglove_client.mjs ws://HOST:PORT");
  process.exit(2);
}

const expected = {
  "/contourd/status": "contour.v1.Status",
  "/contourd/force": "foxglove.Vector3",
  "/contourd/tip": "foxglove.PoseInFrame",
  "/contourd/contour": "foxglove.SceneUpdate",
};
// The contour channel carries messages once points are recorded; the others with each status.
const mustDecode = ["/contourd/status", "/contourd/force", "/contourd/tip"];

function fail(message) {
  console.error("FAIL: " + message);
  process.exit(1);
}

const timer = setTimeout(() => fail("not every channel delivered a message within 20 s"), 20000);
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const bySubscription = new Map();
const decoded = new Set();
let serverInfo = null;

client.on("error", (e) => fail("client error: " + (e && e.message)));
client.on("serverInfo", (info) => {
  serverInfo = info;
  if (typeof info.name !== "string" || !Array.isArray(info.capabilities))
    fail("serverInfo without name or capabilities: " + JSON.stringify(info));
  console.log("serverInfo " + info.name);
});
client.on("advertise", (channels) => {
  if (!serverInfo) fail("advertise before serverInfo");
  const topics = new Map(channels.map((c) => [c.topic, c]));
  for (const [topic, schemaName] of Object.entries(expected)) {
    const c = topics.get(topic);
    if (!c) fail("no channel " + topic + " among " + [...topics.keys()].join(", "));
    if (c.encoding !== "protobuf") fail(topic + ": encoding " + c.encoding);
    if (c.schemaName !== schemaName) fail(topic + ": schema " + c.schemaName);
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(c.schema, "base64"));
    const root = protobuf.Root.fromDescriptor(set);
    const type = root.lookupType(schemaName);
    const id = client.subscribe(c.id);
    bySubscription.set(id, { topic, type });
    console.log("advertised " + topic + " " + schemaName + " (channel " + c.id + ")");
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const sub = bySubscription.get(subscriptionId);
  if (!sub) fail("a message for unknown subscription " + subscriptionId);
  if (typeof timestamp !== "bigint" || timestamp <= 0n) fail("bad log time " + timestamp);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const msg = sub.type.toObject(sub.type.decode(bytes), { longs: String, enums: String });
  if (!decoded.has(sub.topic)) {
    decoded.add(sub.topic);
    if (sub.topic === "/contourd/status") {
      if (msg.backend !== "sim") fail("status backend " + msg.backend);
      console.log("decoded contour.v1.Status: phase " + msg.phase_name + ", backend " + msg.backend);
    } else if (sub.topic === "/contourd/tip") {
      if (msg.frame_id !== "table" || !msg.pose || !msg.pose.position) fail("tip " + JSON.stringify(msg));
      console.log("decoded foxglove.PoseInFrame: " + JSON.stringify(msg.pose.position));
    } else {
      console.log("decoded " + sub.type.fullName.replace(/^\./, "") + " on " + sub.topic);
    }
  }
  if (mustDecode.every((t) => decoded.has(t))) {
    clearTimeout(timer);
    ws.close();
    process.exit(0);
  }
});
