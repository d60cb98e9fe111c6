// Decoders from a channel's schema as the file or the server carries it: protobuf through
// protobufjs from the embedded FileDescriptorSet, JSON through JSON.parse. Shared by both checks.
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

export function protobufType(schemaName, descriptorSetBytes) {
  const set = descriptor.FileDescriptorSet.decode(descriptorSetBytes);
  const root = protobuf.Root.fromDescriptor(set);
  return root.lookupType(schemaName);
}

// A decoder (bytes -> plain object, 64-bit integers as numbers, bytes as Uint8Array).
export function decoderFor(encoding, schemaName, schemaBytes) {
  if (encoding === "protobuf") {
    const type = protobufType(schemaName, schemaBytes);
    return (data) =>
      type.toObject(type.decode(data), { longs: Number, enums: Number, defaults: true });
  }
  if (encoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  throw new Error(`no decoder for message encoding ${encoding}`);
}

const FOXGLOVE_SPATIAL = new Set(["foxglove.SceneUpdate", "foxglove.FrameTransforms"]);

// What the checks report of the Foxglove messages: the transform tree, the frames named by
// spatial messages, the scene entities, the logs, and sampled link poses with the joints of the
// same instant (for the Pinocchio comparison on the Python side).
export class Collector {
  constructor({ sampleEvery = 10 } = {}) {
    this.topics = {};
    this.parents = {}; // child frame -> set of parent frames
    this.named = {}; // frame -> first topic naming it
    this.entities = {};
    this.logs = [];
    this.samples = [];
    this.sampleEvery = sampleEvery;
    this.nTf = 0;
    this.lastJoints = null;
    this.models = [];
    this.latest = {}; // child frame -> its last pose
  }

  add(topic, schemaName, encoding, message, logTimeNs) {
    const t = (this.topics[topic] ??= { schema: schemaName, encoding, count: 0 });
    t.count += 1;
    if (schemaName === "foxglove.FrameTransforms") {
      this.#transforms(topic, message);
    } else if (schemaName === "foxglove.SceneUpdate") {
      this.#scene(topic, message);
    } else if (schemaName === "foxglove.Log") {
      this.lastLog = message.message;
      if (this.logs.length < 5000) {
        this.logs.push({ level: message.level, name: message.name, message: message.message });
      }
    } else if (topic === "/joints/state") {
      const ts = message.timestamp ?? {};
      const position = Object.fromEntries(message.joints.map((j) => [j.name, j.position]));
      this.lastJoints = { stamp: [ts.seconds ?? 0, ts.nanos ?? 0], position };
    }
    if (FOXGLOVE_SPATIAL.has(schemaName)) t.spatial = true;
  }

  #name(frame, topic) {
    this.named[frame] ??= topic;
  }

  #transforms(topic, message) {
    const poses = {};
    for (const tf of message.transforms) {
      (this.parents[tf.child_frame_id] ??= new Set()).add(tf.parent_frame_id);
      this.#name(tf.parent_frame_id, topic);
      this.#name(tf.child_frame_id, topic);
      const p = tf.translation, r = tf.rotation;
      poses[tf.child_frame_id] = { parent: tf.parent_frame_id, p: [p.x, p.y, p.z], q: [r.x, r.y, r.z, r.w] };
      this.latest[tf.child_frame_id] = poses[tf.child_frame_id];
    }
    if (topic !== "/tf") return;
    this.nTf += 1;
    if (this.nTf % this.sampleEvery === 1 && this.lastJoints !== null) {
      const ts = message.transforms[0]?.timestamp ?? {};
      this.samples.push({ joints: this.lastJoints, stamp: [ts.seconds ?? 0, ts.nanos ?? 0], poses });
    }
  }

  #scene(topic, message) {
    for (const entity of message.entities) {
      this.#name(entity.frame_id, topic);
      const e = (this.entities[`${topic}:${entity.id}`] ??= {
        topic, frame: entity.frame_id, lines: 0, points: 0, spheres: 0, models: 0, colors: 0,
      });
      for (const line of entity.lines) {
        e.lines += 1;
        e.points += line.points.length;
        e.colors += line.colors.length;
      }
      for (const sphere of entity.spheres) e.spheres += 1;
      for (const model of entity.models) {
        e.models += 1;
        const d = model.data;
        const magic = d.length >= 4 ? new TextDecoder().decode(d.subarray(0, 4)) : "";
        this.models.push({ entity: entity.id, frame: entity.frame_id, media: model.media_type, bytes: d.length, magic, url: model.url });
      }
    }
  }

  // The transform tree: each child has one parent, one root, every named frame in it.
  report(extra = {}) {
    const parents = Object.fromEntries(Object.entries(this.parents).map(([c, s]) => [c, [...s]]));
    const frames = new Set(Object.keys(parents));
    for (const ps of Object.values(parents)) for (const p of ps) frames.add(p);
    const roots = [...frames].filter((f) => !(f in parents));
    const connected = {};
    for (const f of frames) {
      let at = f, hops = 0;
      while (at in parents && hops < 100) { at = parents[at][0]; hops += 1; }
      connected[f] = at;
    }
    const unknown = Object.keys(this.named).filter((f) => !frames.has(f));
    return {
      topics: this.topics, parents, roots, rootOf: connected, unknownFrames: unknown,
      named: this.named, entities: this.entities, models: this.models, logs: this.logs,
      samples: this.samples, latest: this.latest, ...extra,
    };
  }
}
