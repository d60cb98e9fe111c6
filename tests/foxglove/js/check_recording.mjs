// Reads an MCAP file with @mcap/core (CRCs checked), decodes every message with the schema the
// file carries (protobufjs / JSON) and prints what tests/foxglove/test_foxglove_outside.py checks.
// Usage: node check_recording.mjs FILE.mcap
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import { Collector, decoderFor } from "./decode.mjs";

const handle = await open(process.argv[2], "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, size) => {
    const buffer = new Uint8Array(Number(size));
    await handle.read(buffer, 0, Number(size), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
const decoders = new Map();
for (const [id, channel] of reader.channelsById) {
  const schema = reader.schemasById.get(channel.schemaId);
  decoders.set(id, {
    topic: channel.topic, schema: schema.name, encoding: channel.messageEncoding,
    schemaEncoding: schema.encoding,
    decode: decoderFor(channel.messageEncoding, schema.name, schema.data),
  });
}
const collector = new Collector();
let n = 0, first = null, last = null, previous = 0n, ordered = true;
for await (const message of reader.readMessages()) {
  const d = decoders.get(message.channelId);
  collector.add(d.topic, d.schema, d.encoding, d.decode(message.data), message.logTime);
  n += 1;
  first ??= message.logTime;
  last = message.logTime;
  if (message.logTime < previous) ordered = false;
  previous = message.logTime;
}
await handle.close();
const schemaEncodings = Object.fromEntries([...decoders.values()].map((d) => [d.topic, d.schemaEncoding]));
const summaryCount = Number(reader.statistics?.messageCount ?? -1);
console.log(JSON.stringify(collector.report({
  messages: n, summaryCount, ordered, schemaEncodings,
  start: first === null ? null : first.toString(), end: last === null ? null : last.toString(),
})));
