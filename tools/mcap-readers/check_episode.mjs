// Opens TacWAM episodes with the public TypeScript MCAP reader (@mcap/core, indexed) and
// decodes every message with protobufjs from the descriptors in the file alone, then checks
// Foxglove's conventions (/joint_states, /tf, one .proto file per tacwam schema).
//
//   cd tools/mcap-readers && npm install && node check_episode.mjs ../../runs/demos/*.mcap
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

async function check(path) {
  const errors = [];
  const handle = await open(path, "r");
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: await loadDecompressHandlers(),
  });
  const types = new Map();
  for (const [id, schema] of reader.schemasById) {
    const set = descriptor.FileDescriptorSet.decode(schema.data);
    if (schema.name.startsWith("tacwam.")) {
      const files = set.file.map((f) => f.name);
      const want = schema.name.replace(".", "/") + ".proto";
      if (files.length !== 1 || files[0] !== want) errors.push(`${schema.name} embeds ${files}`);
    }
    types.set(id, protobuf.Root.fromDescriptor(set).lookupType(schema.name));
  }
  const counts = {};
  const frames = new Set();
  for await (const msg of reader.readMessages()) {
    const channel = reader.channelsById.get(msg.channelId);
    const decoded = types.get(channel.schemaId).decode(msg.data);
    counts[channel.topic] = (counts[channel.topic] ?? 0) + 1;
    if (channel.topic === "/joint_states") {
      const names = decoded.joints.map((j) => j.name);
      if (names.slice(0, 6).join() !== "joint1,joint2,joint3,joint4,joint5,joint6") errors.push(`names ${names}`);
    } else if (channel.topic === "/tf") {
      for (const t of decoded.transforms) {
        frames.add(t.childFrameId);
        frames.add(t.parentFrameId);
      }
    }
  }
  for (const f of ["base_link", "link6", "tactile_left", "tactile_right", "camera_overhead", "camera_wrist"]) {
    if (!frames.has(f)) errors.push(`frame ${f} has no transform`);
  }
  if (!counts["/joint_states"] || counts["/joint_states"] !== counts["/joint_state"]) errors.push("joint_states count");
  let clock;
  for (const idx of reader.metadataIndexes) {
    if (idx.name === "tacwam.episode") {
      for await (const m of reader.readMetadata({ name: idx.name })) clock = m.metadata.get("clock");
    }
  }
  if (clock !== "episode" && clock !== "unix") errors.push(`clock ${clock}`);
  await handle.close();
  console.log(`${path}: clock ${clock}, ` + Object.entries(counts).map(([t, n]) => `${t} ${n}`).join(", "));
  return errors;
}

let bad = 0;
for (const path of process.argv.slice(2)) {
  for (const e of await check(path)) {
    console.log(`  ERROR ${e}`);
    bad += 1;
  }
}
console.log(bad === 0 ? "OK" : `FAIL: ${bad} problems`);
process.exit(bad === 0 ? 0 : 1);
