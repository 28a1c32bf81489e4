// Independent MCAP check: read a gtsjax log with TypeScript's @mcap/core (not the Python writer's
// own library). Usage: node read_mcap.mjs FILE.mcap  -> prints one JSON summary line, exit 0;
// any reader error -> message on stderr, exit 1.
import { open } from "node:fs/promises";
import { readFileSync } from "node:fs";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";

const decompressHandlers = {
  zstd: (buf, size) => {
    const out = decompress(buf);
    if (BigInt(out.byteLength) !== size) throw new Error(`zstd: ${out.byteLength} bytes, expected ${size}`);
    return out;
  },
};

async function main(path) {
  // 1. Indexed reading through the summary section (what Foxglove does with a seekable file).
  const fh = await open(path, "r");
  const readable = {
    size: async () => BigInt((await fh.stat()).size),
    read: async (offset, length) => {
      const buf = new Uint8Array(Number(length));
      await fh.read(buf, 0, Number(length), Number(offset));
      return buf;
    },
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const topics = {};
  const schemaOf = {};
  for (const ch of reader.channelsById.values()) {
    schemaOf[ch.topic] = reader.schemasById.get(ch.schemaId)?.name ?? "";
  }
  let n = 0;
  let lastTime = -1n;
  let ordered = true;
  const td = new TextDecoder();
  let jsonOk = 0;
  for await (const msg of reader.readMessages()) {
    const ch = reader.channelsById.get(msg.channelId);
    topics[ch.topic] = (topics[ch.topic] ?? 0) + 1;
    if (msg.logTime < lastTime) ordered = false;
    lastTime = msg.logTime;
    if (ch.messageEncoding === "json") { JSON.parse(td.decode(msg.data)); jsonOk++; }
    n++;
  }
  const metadata = [];
  for await (const m of reader.readMetadata()) metadata.push(m.name);
  await fh.close();

  // 2. Streaming every record with CRC validation (no index used).
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(readFileSync(path));
  let streamed = 0;
  let footer = false;
  for (let rec; (rec = stream.nextRecord()); ) {
    if (rec.type === "Message") streamed++;
    if (rec.type === "Footer") footer = true;
  }
  if (!stream.done()) throw new Error("stream reader: file did not end cleanly");
  console.log(JSON.stringify({ messages: n, streamed, footer, ordered, json_parsed: jsonOk, topics,
                               schemas: schemaOf, metadata,
                               chunks: reader.chunkIndexes.length }));
}

main(process.argv[2]).catch((e) => { console.error(`@mcap/core: ${e.message ?? e}`); process.exit(1); });
