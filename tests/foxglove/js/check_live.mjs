// Connects to a Foxglove WebSocket server with @foxglove/ws-protocol, subscribes to every
// advertised channel, decodes each message with the advertised schema and prints what
// tests/foxglove/test_foxglove_outside.py checks.
// Usage: node check_live.mjs ws://127.0.0.1:PORT SECONDS UNTIL_LOG READY_FILE [SERVICE]
// It ends after SECONDS, or once a /log message matches the regular expression UNTIL_LOG; READY_FILE is written once
// the server has advertised its channels and they are subscribed. SERVICE: called once (JSON
// request {}) when advertised; its response is reported.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";
import { Collector, decoderFor } from "./decode.mjs";

import { writeFileSync } from "node:fs";

const { FoxgloveClient } = wsProtocol;
const [url, seconds, untilLog, readyFile, serviceName] = process.argv.slice(2);
// foxglove-sdk's server (0.30) names the protocol foxglove.sdk.v1; ws-protocol's client says
// foxglove.websocket.v1: both are offered, the server picks the one it speaks.
const client = new FoxgloveClient({
  ws: new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
const collector = new Collector({ sampleEvery: 10 });
const subscriptions = new Map();
const advertised = {};
let services = [];
const serviceCalls = [];
let serverInfo = null;
let errors = [];
let n = 0;
const done = () => {
  client.close();
  const report = JSON.stringify(collector.report({ messages: n, advertised, services, serviceCalls, serverInfo, errors }));
  // A pipe's writes are asynchronous in Node: exit once the report is out, not before.
  process.stdout.write(report + "\n", () => process.exit(0));
};
const timer = setTimeout(done, Number(seconds) * 1000);
client.on("serverInfo", (info) => { serverInfo = info; });
client.on("error", (error) => { errors.push(String(error)); });
client.on("advertiseServices", (list) => {
  services = services.concat(list.map((s) => s.name));
  const wanted = list.find((s) => s.name === serviceName);
  if (wanted) {
    client.sendServiceCallRequest({
      serviceId: wanted.id, callId: 1, encoding: "json", data: new TextEncoder().encode("{}"),
    });
  }
});
client.on("serviceCallResponse", (response) => {
  const bytes = new Uint8Array(response.data.buffer, response.data.byteOffset, response.data.byteLength);
  serviceCalls.push({ callId: response.callId, response: JSON.parse(new TextDecoder().decode(bytes)) });
});
client.on("serviceCallFailure", (failure) => { serviceCalls.push({ callId: failure.callId, failure: failure.message }); });
client.on("advertise", (channels) => {
  for (const channel of channels) {
    const bytes = channel.encoding === "protobuf"
      ? Uint8Array.from(Buffer.from(channel.schema, "base64"))
      : new TextEncoder().encode(channel.schema);
    advertised[channel.topic] = { schema: channel.schemaName, encoding: channel.encoding };
    const decode = decoderFor(channel.encoding, channel.schemaName, bytes);
    subscriptions.set(client.subscribe(channel.id), { channel, decode });
  }
  writeFileSync(readyFile, String(subscriptions.size));
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const s = subscriptions.get(subscriptionId);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  collector.add(s.channel.topic, s.channel.schemaName, s.channel.encoding, s.decode(bytes), timestamp);
  n += 1;
  if (s.channel.topic === "/log" && new RegExp(untilLog).test(collector.lastLog)) {
    clearTimeout(timer);
    setTimeout(done, 500); // what is still in flight: the trace's last chunk
  }
});
