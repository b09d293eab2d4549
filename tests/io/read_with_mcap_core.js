// Read an MCAP file with @mcap/core (the TypeScript reader Foxglove uses) and check every
// message of a foxglove.* schema against @foxglove/schemas' published JSON schema (ajv).
// Usage: node read_with_mcap_core.js FILE.mcap  ->  prints a JSON summary on stdout.
"use strict";
const fs = require("fs");
const { McapIndexedReader } = require("@mcap/core");
const { decompress } = require("fzstd");
const Ajv = require("ajv");
const published = require("@foxglove/schemas/jsonschema");

async function main(path) {
  const fd = fs.openSync(path, "r");
  const readable = {
    size: async () => BigInt(fs.fstatSync(fd).size),
    read: async (offset, size) => {
      const buf = Buffer.alloc(Number(size));
      fs.readSync(fd, buf, 0, Number(size), Number(offset));
      return buf;
    },
  };
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: {
      zstd: (data, size) => decompress(data, new Uint8Array(Number(size))),
    },
  });
  const ajv = new Ajv({ strict: false, allErrors: false });
  const validators = {};
  const topics = {};
  const errors = [];
  for await (const msg of reader.readMessages()) {
    const channel = reader.channelsById.get(msg.channelId);
    const schema = reader.schemasById.get(channel.schemaId);
    const entry = (topics[channel.topic] ??= {
      schema: schema.name, encoding: channel.messageEncoding, count: 0, validated: 0,
    });
    entry.count += 1;
    const obj = JSON.parse(Buffer.from(msg.data).toString("utf8"));
    if (schema.name.startsWith("foxglove.")) {
      const name = schema.name.slice("foxglove.".length);
      if (!published[name]) {
        errors.push(`${channel.topic}: no published schema ${schema.name}`);
        continue;
      }
      const validate = (validators[name] ??= ajv.compile(published[name]));
      if (!validate(obj) && errors.length < 5) {
        errors.push(`${channel.topic} @${msg.logTime}: ${ajv.errorsText(validate.errors)}`);
      }
      entry.validated += 1;
    }
  }
  process.stdout.write(JSON.stringify({ topics, errors }));
}

main(process.argv[2]).catch((err) => {
  process.stderr.write(String(err && err.stack ? err.stack : err));
  process.exit(1);
});
