// Decodes an episode file's protobuf channels as Foxglove does, with the JavaScript libraries
// it builds on: the MCAP indexed reader (@mcap/core, zstd chunks through @mcap/support), each
// channel's schema (a FileDescriptorSet) loaded by protobufjs, the message type looked up by
// the schema's name. Prints the messages per topic and the 200th message of each.
//
//   cd tools/foxglove_check && npm install && node check.mjs EPISODE.mcap
import { readFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import protobufjs from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const path = process.argv[2];
if (!path) {
  console.error("usage: node check.mjs EPISODE.mcap");
  process.exit(2);
}
const bytes = await readFile(path);
const readable = {
  size: async () => BigInt(bytes.length),
  read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
const types = new Map();
for (const [id, channel] of reader.channelsById) {
  if (channel.messageEncoding !== "protobuf") continue;
  const schema = reader.schemasById.get(channel.schemaId);
  const root = protobufjs.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
  types.set(id, root.lookupType(schema.name));
}
const counts = {};
const shown = {};
for await (const message of reader.readMessages()) {
  const type = types.get(message.channelId);
  if (!type) continue;
  const topic = reader.channelsById.get(message.channelId).topic;
  const decoded = type.toObject(type.decode(message.data), { longs: Number });
  counts[topic] = (counts[topic] ?? 0) + 1;
  if (counts[topic] === 200) shown[topic] = decoded;
}
console.log(JSON.stringify(counts));
for (const [topic, decoded] of Object.entries(shown)) console.log(topic, JSON.stringify(decoded).slice(0, 200));
