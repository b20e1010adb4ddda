// A real Foxglove WebSocket client for tests: @foxglove/ws-protocol's FoxgloveClient over `ws`,
// offering the foxglove-sdk server's subprotocol "foxglove.sdk.v1". It subscribes to every
// channel the server advertises, decodes every message (protobuf through the FileDescriptorSet
// the channel advertises, with protobufjs; JSON with JSON.parse) and exits once every channel has
// delivered at least one decoded message.
//
//   node tools/mcap-check/ws-client.mjs URL [--timeout S] [--playback] [--seek-fraction F] [--until-close]
//
// --until-close (a viewer for benchmarks): keep watching until the server closes the connection.
//
// --playback: the server is a recording being played (hotspot replay play --foxglove). The 0.8
// client has no playback control, so this script speaks the SDK's documented binary messages
// itself on the same socket: it sends PlaybackControlRequest (client opcode 3: command u8
// 0 play / 1 pause, speed f32, had_seek u8, seek_time u64, request_id_len u32, request_id) and
// reads PlaybackState (server opcode 5: status u8 0 playing / 1 paused / 2 buffering / 3 ended,
// current_time u64, speed f32, did_seek u8, request_id_len u32, request_id), all little-endian.
// Sequence: play at speed 100 until every channel has delivered (that takes the whole recording,
// so the state is then usually "ended"), pause, seek to start + F * (end - start) while paused,
// play again, and check the state answers (playing; paused or ended; paused with did_seek at the
// seek time; playing) and that the messages after the seek are stamped at or after the seek time.
//
// Prints one JSON line {url, subprotocol, server, channels: {topic: {schema, encoding, count,
// first_ns, last_ns, fields}}, time_ns, playback} and exits 0 on success, 1 on failure or timeout.
import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";
import net from "node:net";

const { FoxgloveClient } = wsProtocol;
const SUBPROTOCOL = "foxglove.sdk.v1";
const args = process.argv.slice(2);
const url = args[0];
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const timeoutS = Number(opt("--timeout", "30"));
const playback = args.includes("--playback");
const seekFraction = Number(opt("--seek-fraction", "0.5"));
// --until-close: a viewer for benchmarks: stay subscribed until the server goes away, then report
const untilClose = args.includes("--until-close");
if (!url) {
  process.stderr.write("usage: node ws-client.mjs URL [--timeout S] [--playback] [--seek-fraction F]\n");
  process.exit(2);
}

const report = { url, subprotocol: null, server: null, channels: {}, time_ns: null, playback: null, errors: [] };
const channels = new Map(); // channel id -> {topic, decode}
const bySub = new Map(); // subscription id -> channel id
const textDecoder = new TextDecoder();

// --no-decode: receive every message but do not decode it (a benchmark's stand-in for a viewer
// whose decoding runs elsewhere: the server's work is the same, the client's CPU is the socket's)
const noDecode = args.includes("--no-decode");
// one decoder per schema, not per channel: the server advertises the same schema on many
// channels (every robot's scene and location), and building a protobufjs Root from a
// FileDescriptorSet is the costly part (as a Foxglove app, which also parses a schema once)
const decoders = new Map();
function decoderFor(ch) {
  if (noDecode) return (bytes) => ({ bytes: bytes.length });
  const key = `${ch.encoding}\0${ch.schemaName}\0${ch.schema}`;
  let decode = decoders.get(key);
  if (decode) return decode;
  if (ch.encoding === "json") {
    decode = (bytes) => JSON.parse(textDecoder.decode(bytes));
  } else if (ch.encoding === "protobuf") {
    const fds = descriptor.FileDescriptorSet.decode(Buffer.from(ch.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(fds).lookupType(ch.schemaName);
    decode = (bytes) => type.decode(bytes); // a message object: its own keys are the fields set
  } else {
    throw new Error(`channel ${ch.topic}: unsupported encoding ${ch.encoding}`);
  }
  decoders.set(key, decode);
  return decode;
}

let finished = false;
function finish(ok, why) {
  if (finished) return; // messages keep arriving while the report is written: report once
  finished = true;
  if (why) report.errors.push(why);
  report.ok = ok && report.errors.length === 0;
  const code = report.ok ? 0 : 1;
  // stdout to a pipe is asynchronous: exit only once the report is written and the socket is
  // closed politely (the server logs a reset otherwise)
  process.stdout.write(JSON.stringify(report) + "\n", () => {
    ws.once("close", () => process.exit(code));
    ws.close();
    setTimeout(() => process.exit(code), 2000).unref();
  });
}

// --wait-server S: a viewer that is running before the mission (as a Foxglove app is): print
// "waiting" on stderr, then poll the server's TCP port until it accepts (at most S s)
const waitServerS = Number(opt("--wait-server", "0"));
if (waitServerS > 0) {
  const { hostname, port } = new URL(url);
  const host = hostname.replace(/^\[|\]$/g, "");
  const until = Date.now() + waitServerS * 1000;
  process.stderr.write("waiting\n");
  for (;;) {
    const up = await new Promise((resolve) => {
      const s = net.connect({ host, port: Number(port) });
      s.once("connect", () => { s.destroy(); resolve(true); });
      s.once("error", () => resolve(false));
    });
    if (up) break;
    if (Date.now() > until) {
      process.stdout.write(JSON.stringify({ ...report, ok: false, errors: [`no server at ${url} within ${waitServerS} s`] }) + "\n");
      process.exit(1);
    }
    await new Promise((r) => setTimeout(r, 20));
  }
}

const timer = setTimeout(() => {
  const missing = [...channels.values()].filter((c) => report.channels[c.topic].count === 0).map((c) => c.topic);
  finish(false, `timeout after ${timeoutS} s; channels without a message: ${missing.join(", ")}`);
}, timeoutS * 1000);

const ws = new WebSocket(url, [SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });

// ------------------------------------------------------------------ playback control (SDK spec)
const pb = { states: [], step: "start", seekTime: null, afterSeek: [] };
let requestCounter = 0;
function sendPlayback(command, speed, seekTime) {
  const id = `req-${++requestCounter}`;
  const idBytes = Buffer.from(id, "utf8");
  const buf = Buffer.alloc(1 + 1 + 4 + 1 + 8 + 4 + idBytes.length);
  let o = 0;
  buf.writeUInt8(3, o); o += 1; // client binary opcode: PlaybackControlRequest
  buf.writeUInt8(command === "play" ? 0 : 1, o); o += 1;
  buf.writeFloatLE(speed, o); o += 4;
  buf.writeUInt8(seekTime === null ? 0 : 1, o); o += 1;
  buf.writeBigUInt64LE(seekTime === null ? 0n : BigInt(seekTime), o); o += 8;
  buf.writeUInt32LE(idBytes.length, o); o += 4;
  idBytes.copy(buf, o);
  ws.send(buf);
  return id;
}
function parsePlaybackState(data) {
  const b = Buffer.from(data);
  if (b.readUInt8(0) !== 5) return null;
  const n = b.readUInt32LE(1 + 1 + 8 + 4 + 1);
  return {
    status: ["playing", "paused", "buffering", "ended"][b.readUInt8(1)] ?? b.readUInt8(1),
    current_time: b.readBigUInt64LE(2).toString(),
    speed: b.readFloatLE(10),
    did_seek: b.readUInt8(14) !== 0,
    request_id: n ? b.subarray(19, 19 + n).toString("utf8") : null,
  };
}
ws.on("message", (data, isBinary) => {
  if (!isBinary) return;
  const st = parsePlaybackState(data);
  if (st) onPlaybackState(st);
});
let pending = null;
function onPlaybackState(st) {
  pb.states.push(st);
  if (!pending || st.request_id !== pending.id) return;
  const want = pending;
  pending = null;
  want.resolve(st);
}
function request(command, speed, seekTime = null) {
  return new Promise((resolve) => {
    pending = { id: null, resolve };
    pending.id = sendPlayback(command, speed, seekTime);
  });
}

// ------------------------------------------------------------------ the protocol
client.on("error", (e) => {
  // The 0.8 client does not know the SDK's PlaybackState opcode (5): handled above.
  if (String(e?.message ?? e).includes("opcode in binary message: 5")) return;
  report.errors.push(String(e?.message ?? e));
});
client.on("open", () => { report.subprotocol = ws.protocol; });
client.on("close", () => {
  if (untilClose) {
    clearTimeout(timer);
    finish(Object.values(report.channels).some((c) => c.count > 0), undefined);
  }
});
client.on("serverInfo", (info) => {
  report.server = { name: info.name, capabilities: info.capabilities, dataStartTime: info.dataStartTime ?? null,
                    dataEndTime: info.dataEndTime ?? null };
});
client.on("time", (t) => { report.time_ns = t.timestamp.toString(); });
client.on("advertise", (list) => {
  for (const ch of list) {
    let decode;
    try {
      decode = decoderFor(ch);
    } catch (e) {
      report.errors.push(String(e.message));
      continue;
    }
    channels.set(ch.id, { topic: ch.topic, decode });
    report.channels[ch.topic] = { schema: ch.schemaName, encoding: ch.encoding, count: 0, first_ns: null,
                                  last_ns: null, fields: null };
    bySub.set(client.subscribe(ch.id), ch.id);
  }
  if (playback && pb.step === "start") {
    pb.step = "playing";
    request("play", 100.0).then((st) => { pb.play = st; });
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const ch = channels.get(bySub.get(subscriptionId));
  if (!ch) return;
  const r = report.channels[ch.topic];
  let msg;
  try {
    msg = ch.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  } catch (e) {
    report.errors.push(`${ch.topic}: cannot decode: ${e.message}`);
    return;
  }
  if (msg === null || typeof msg !== "object" || Object.keys(msg).length === 0) {
    report.errors.push(`${ch.topic}: decoded to an empty message`);
    return;
  }
  r.count += 1;
  r.first_ns ??= timestamp.toString();
  r.last_ns = timestamp.toString();
  r.fields ??= Object.keys(msg).sort();
  if (msg.data instanceof Uint8Array) r.data_bytes = msg.data.length; // a Grid's cells
  if (pb.step === "after-seek") pb.afterSeek.push(timestamp);
  check();
});

function allChannelsHeard() {
  return channels.size > 0 && [...channels.values()].every((c) => report.channels[c.topic].count > 0);
}

async function seekPhase() {
  pb.step = "seeking";
  const start = BigInt(report.server.dataStartTime?.sec ?? 0) * 1000000000n + BigInt(report.server.dataStartTime?.nsec ?? 0);
  const end = BigInt(report.server.dataEndTime?.sec ?? 0) * 1000000000n + BigInt(report.server.dataEndTime?.nsec ?? 0);
  const target = start + BigInt(Math.floor(Number(end - start) * seekFraction));
  pb.pause = await request("pause", 100.0);
  pb.seekTime = target.toString();
  pb.seek = await request("pause", 100.0, target);
  pb.step = "after-seek";
  pb.resume = await request("play", 100.0);
  check();
}

function check() {
  if (finished || untilClose || !allChannelsHeard()) return;
  if (!playback) {
    clearTimeout(timer);
    finish(true);
    return;
  }
  if (pb.step === "playing" && pb.play) {
    seekPhase().catch((e) => finish(false, String(e)));
    return;
  }
  if (pb.step === "after-seek" && pb.resume && pb.afterSeek.length >= 3) {
    clearTimeout(timer);
    report.playback = {
      play: pb.play, pause: pb.pause, seek: pb.seek, resume: pb.resume, seek_time: pb.seekTime,
      after_seek_min_ns: pb.afterSeek.reduce((a, b) => (b < a ? b : a)).toString(),
      after_seek_count: pb.afterSeek.length, states: pb.states.length,
    };
    const bad = [];
    if (pb.play.status !== "playing") bad.push(`play answered ${pb.play.status}`);
    // every channel has spoken only once the end is reached, so a pause then may find "ended"
    if (!["paused", "ended"].includes(pb.pause.status)) bad.push(`pause answered ${pb.pause.status}`);
    if (pb.seek.status !== "paused") bad.push(`seek (paused) answered ${pb.seek.status}`);
    if (pb.resume.status !== "playing") bad.push(`play after the seek answered ${pb.resume.status}`);
    if (!pb.seek.did_seek) bad.push("seek answered without did_seek");
    if (BigInt(pb.seek.current_time) !== BigInt(pb.seekTime)) bad.push(`seek answered time ${pb.seek.current_time}`);
    if (pb.afterSeek.some((t) => t < BigInt(pb.seekTime))) bad.push("a message after the seek is older than the seek time");
    finish(bad.length === 0, bad.join("; ") || undefined);
  }
}
