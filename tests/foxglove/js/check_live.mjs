// Connects to a Foxglove WebSocket server with @foxglove/ws-protocol, subscribes to every
// advertised channel, decodes each message with the advertised schema and prints what
// tests/foxglove/test_foxglove_outside.py checks.
// Usage: node check_live.mjs ws://127.0.0.1:PORT SECONDS [TOPIC_TO_WAIT_FOR ...]
import { FoxgloveClient } from "@foxglove/ws-protocol";
import WebSocket from "ws";
import { Collector, decoderFor } from "./decode.mjs";

const [url, seconds, ...waitFor] = process.argv.slice(2);
const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
const collector = new Collector({ sampleEvery: 10 });
const subscriptions = new Map();
const advertised = {};
let services = [];
let serverInfo = null;
let errors = [];
let n = 0;
const done = () => {
  client.close();
  console.log(JSON.stringify(collector.report({ messages: n, advertised, services, serverInfo, errors })));
  process.exit(0);
};
const timer = setTimeout(done, Number(seconds) * 1000);
client.on("serverInfo", (info) => { serverInfo = info; });
client.on("error", (error) => { errors.push(String(error)); });
client.on("advertiseServices", (list) => { services = services.concat(list.map((s) => s.name)); });
client.on("advertise", (channels) => {
  for (const channel of channels) {
    const bytes = channel.encoding === "protobuf"
      ? Uint8Array.from(Buffer.from(channel.schema, "base64"))
      : new TextEncoder().encode(channel.schema);
    advertised[channel.topic] = { schema: channel.schemaName, encoding: channel.encoding };
    const decode = decoderFor(channel.encoding, channel.schemaName, bytes);
    subscriptions.set(client.subscribe(channel.id), { channel, decode });
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const s = subscriptions.get(subscriptionId);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  collector.add(s.channel.topic, s.channel.schemaName, s.channel.encoding, s.decode(bytes), timestamp);
  n += 1;
  if (waitFor.length && waitFor.every((topic) => (collector.topics[topic]?.count ?? 0) > 0)) {
    clearTimeout(timer);
    done();
  }
});
