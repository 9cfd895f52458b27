// Read a closed timeseries.mcap with @mcap/core's indexed reader (chunk indexes and summary),
// decode every message as JSON, and print what was found as one JSON line.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";

const handle = await open(process.argv[2], "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({ readable });
const decoder = new TextDecoder();
let messages = 0;
let undecodable = 0;
let monotonic = true;
let last = -1n;
let lastSeq = -1;
for await (const message of reader.readMessages()) {
  messages += 1;
  try {
    const value = JSON.parse(decoder.decode(message.data));
    if (typeof value.fresh !== "boolean") undecodable += 1;
    if (value.seq <= lastSeq) monotonic = false;
    lastSeq = value.seq;
  } catch {
    undecodable += 1;
  }
  if (message.logTime < last) monotonic = false;
  last = message.logTime;
}
await handle.close();
console.log(
  JSON.stringify({
    messages,
    undecodable,
    monotonic,
    chunks: reader.chunkIndexes.length,
    statistics_messages: Number(reader.statistics?.messageCount ?? -1n),
    channels: [...reader.channelsById.values()].map((c) => c.topic),
    schemas: [...reader.schemasById.values()].map((s) => s.encoding),
  }),
);
