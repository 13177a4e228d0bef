#!/usr/bin/env node
// Reads every message of an MCAP as Foxglove and Lichtblick do: @mcap/core's indexed reader
// (zstd chunks through @foxglove/wasm-zstd), protobuf decoded with protobufjs from the schema's
// FileDescriptorSet, JSON with JSON.parse. Prints a JSON summary per topic on stdout
// (tests/outputs/test_foxglove_mcap.py reads it). Usage: node read_mcap.js FILE.mcap
"use strict";

const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const zstd = require("@foxglove/wasm-zstd");

function stampNs(ts) {
  // a google.protobuf.Timestamp decoded to a plain object: {seconds, nanos}
  if (ts == null) return null;
  return (BigInt(ts.seconds ?? 0) * 1000000000n + BigInt(ts.nanos ?? 0)).toString();
}

function decoderFor(schema, messageEncoding) {
  if (messageEncoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (messageEncoding === "protobuf" && schema.encoding === "protobuf") {
    const set = descriptor.FileDescriptorSet.decode(schema.data);
    const root = protobuf.Root.fromDescriptor(set);
    root.resolveAll();
    const type = root.lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { defaults: true, longs: String, arrays: true });
  }
  if (messageEncoding === "cdr" && schema.encoding === "ros2msg") {
    // a kept simulated run's ROS 2 messages: read through the same reader, not decoded here
    return (data) => ({ cdrBytes: data.length });
  }
  throw new Error(`no decoder for ${messageEncoding} / ${schema.encoding}`);
}

function stampOf(msg) {
  if (msg.timestamp) return stampNs(msg.timestamp);
  if (Array.isArray(msg.entities) && msg.entities.length > 0) return stampNs(msg.entities[0].timestamp);
  if (Array.isArray(msg.transforms) && msg.transforms.length > 0) return stampNs(msg.transforms[0].timestamp);
  if (msg.stamp_ns !== undefined) return String(msg.stamp_ns);
  return null;
}

async function main() {
  const path = process.argv[2];
  if (!path) throw new Error("usage: node read_mcap.js FILE.mcap");
  await zstd.isLoaded;
  const handle = await fs.open(path, "r");
  const readable = {
    size: async () => BigInt((await handle.stat()).size),
    read: async (offset, size) => {
      const buf = Buffer.alloc(Number(size));
      await handle.read(buf, 0, Number(size), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: { zstd: (data, size) => zstd.decompress(data, Number(size)) },
  });
  const decoders = new Map();
  const topics = {};
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    decoders.set(id, decoderFor(schema, channel.messageEncoding));
    topics[channel.topic] = {
      schema: schema.name,
      schemaEncoding: schema.encoding,
      messageEncoding: channel.messageEncoding,
      schemaData: schema.encoding === "jsonschema" ? JSON.parse(new TextDecoder().decode(schema.data)) : null,
      count: 0,
      logTimes: [],
      stamps: [],
      fields: null,
      sample: null,
      records: channel.messageEncoding === "json" ? [] : null,
    };
  }
  for await (const message of reader.readMessages()) {
    const channel = reader.channelsById.get(message.channelId);
    const t = topics[channel.topic];
    const decoded = decoders.get(message.channelId)(message.data);
    t.count += 1;
    t.logTimes.push(message.logTime.toString());
    t.stamps.push(stampOf(decoded));
    if (t.sample === null) {
      t.fields = Object.keys(decoded).sort();
      t.sample = decoded;
    }
    if (t.records !== null) {
      // a decision record carries P and Q per sector, as long as R (the Plot panel's `.q[17]`)
      // (a replay's /pcavoid/c<c>/decision; a run log's /pcavoid/decision is another record)
      if (t.schema === "pcavoid.Decision" && /^\/pcavoid\/c\d+\/decision$/.test(channel.topic)) {
        for (const name of ["r", "p", "q"]) {
          if (!Array.isArray(decoded[name]) || decoded[name].length !== decoded.r.length) {
            throw new Error(`${channel.topic}: a decision record without the array ${name}`);
          }
        }
      }
      t.records.push(decoded);
    }
  }
  await handle.close();
  const summary = {
    library: reader.header.library,
    profile: reader.header.profile,
    messageStartTime: reader.statistics?.messageStartTime.toString() ?? null,
    messageEndTime: reader.statistics?.messageEndTime.toString() ?? null,
    topics,
  };
  process.stdout.write(JSON.stringify(summary) + "\n");
}

main().catch((err) => {
  process.stderr.write(`read_mcap: ${err && err.stack ? err.stack : err}\n`);
  process.exit(1);
});
