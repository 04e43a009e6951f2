// Reads a granbeam rig log with @mcap/core's indexed reader and decodes every protobuf
// message with protobufjs from the FileDescriptorSet embedded in the log (as Foxglove does).
// Prints {"samples": {topic: total count}, "gauge1_first": [first five gauge/1 values]}.
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import { readFile } from "node:fs/promises";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const data = await readFile(process.argv[2]);
const readable = {
  size: async () => BigInt(data.byteLength),
  read: async (offset, length) => data.subarray(Number(offset), Number(offset + length)),
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (buffer, size) => decompress(buffer, new Uint8Array(Number(size))) },
});
const types = new Map();
const typeOf = (schema) => {
  if (!types.has(schema.id)) {
    const set = descriptor.FileDescriptorSet.decode(schema.data);
    types.set(schema.id, protobuf.Root.fromDescriptor(set).lookupType(schema.name));
  }
  return types.get(schema.id);
};
const samples = {};
let gauge1 = null;
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const schema = reader.schemasById.get(channel.schemaId);
  if (schema.encoding !== "protobuf" || schema.name !== "granbeam.rig.SampleBlock") continue;
  const block = typeOf(schema).decode(message.data);
  samples[channel.topic] = (samples[channel.topic] ?? 0) + (block.count ?? 0);
  if (block.channel === "gauge/1" && Number(block.seq ?? 0) === 0) {
    let count = 0;
    const deltas = block.counts_delta ?? block.countsDelta;
    gauge1 = deltas.slice(0, 5).map((d) => (count += Number(d)) * block.scale + (block.offset ?? 0));
  }
}
console.log(JSON.stringify({ samples, gauge1_first: gauge1 }));
