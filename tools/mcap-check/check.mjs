// Independent check of MCAP files with the official TypeScript readers (@mcap/core, @mcap/nodejs,
// @mcap/support): nothing here shares code with the project's Python reader and writer.
//
//   node tools/mcap-check/check.mjs FILE...
//
// For each file: open it with the INDEXED reader (footer, summary and summary CRC), read every
// message through the chunk indexes with chunk CRC validation on (compressed chunks through
// @mcap/support's decompress handlers), compare the count with the Statistics record, check that
// every message's channel is in the summary, read every metadata record, and recompute the
// data-section CRC over [0, DataEnd) when the file has one. Prints one JSON line per file,
// {file, ok, messages, channels, error, ...}, and exits 1 if any file fails (2 without files).
import { open } from "node:fs/promises";
import { crc32Final, crc32Init, crc32Update } from "@foxglove/crc";
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const CRC_BLOCK = 1n << 20n;

async function dataSectionCrc(readable, end) {
  let crc = crc32Init();
  for (let offset = 0n; offset < end; offset += CRC_BLOCK) {
    const length = end - offset < CRC_BLOCK ? end - offset : CRC_BLOCK;
    crc = crc32Update(crc, await readable.read(offset, length));
  }
  return crc32Final(crc);
}

async function check(file, decompressHandlers) {
  const result = { file, ok: false, messages: 0, channels: 0, error: null };
  let handle;
  try {
    handle = await open(file, "r");
    const readable = new FileHandleReadable(handle);
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    result.channels = reader.channelsById.size;
    result.chunks = reader.chunkIndexes.length;
    result.profile = reader.header.profile;
    let last = -1n;
    let outOfOrder = 0;
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      if (!reader.channelsById.has(message.channelId)) {
        throw new Error(`message on channel ${message.channelId}, which the summary does not list`);
      }
      if (message.logTime < last) outOfOrder += 1;
      last = message.logTime;
      result.messages += 1;
    }
    if (outOfOrder > 0) throw new Error(`${outOfOrder} messages out of log-time order`);
    const expected = reader.statistics?.messageCount;
    if (expected !== undefined && BigInt(result.messages) !== expected) {
      throw new Error(`read ${result.messages} messages, Statistics says ${expected}`);
    }
    result.metadata = 0;
    for await (const _ of reader.readMetadata()) result.metadata += 1;
    if (reader.dataSectionCrc !== undefined) {
      const crc = await dataSectionCrc(readable, reader.dataEndOffset);
      if (crc !== reader.dataSectionCrc) {
        throw new Error(`data section CRC ${crc} (expected ${reader.dataSectionCrc})`);
      }
      result.data_crc = "ok";
    } else {
      result.data_crc = "absent";
    }
    result.ok = true;
  } catch (error) {
    result.error = String(error?.message ?? error).split("\n")[0];
  } finally {
    await handle?.close();
  }
  return result;
}

const files = process.argv.slice(2);
if (files.length === 0) {
  process.stderr.write("usage: node check.mjs FILE...\n");
  process.exit(2);
}
const decompressHandlers = await loadDecompressHandlers();
let failed = 0;
for (const file of files) {
  const result = await check(file, decompressHandlers);
  if (!result.ok) failed += 1;
  process.stdout.write(JSON.stringify(result) + "\n");
}
process.exit(failed > 0 ? 1 : 0);
