"""Independent check of an advice MCAP file with the PyPI `mcap` reader: every protobuf message
decodes against the FileDescriptorSet in its channel's schema (mcap-protobuf-support), every JSON
message validates against its JSON Schema, and a decoded message has no unknown fields.

Prints {"messages": n, "topics": {...}, "schemas": {topic: schema name}, "metadata": [...],
"attachments": {...}, "first": {topic: [the first messages, as JSON with proto field names]}}.
`--first N` keeps N messages per topic (default 3)."""
import argparse
import json
import math

import jsonschema
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def as_json(value):
    """NaN and infinities as null, as the Rust reader gives them."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: as_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [as_json(v) for v in value]
    return value


def to_dict(msg):
    """Every field by its proto name (64-bit integers as numbers, unlike MessageToDict); an
    absent `optional` field or message as null."""
    out = {}
    for field in msg.DESCRIPTOR.fields:
        value = getattr(msg, field.name)
        repeated = field.is_repeated
        is_message = field.type == field.TYPE_MESSAGE
        if repeated:
            out[field.name] = [to_dict(v) if is_message else v for v in value]
        elif (is_message or field.has_presence) and not msg.HasField(field.name):
            out[field.name] = None
        else:
            out[field.name] = to_dict(value) if is_message else value
    return out


def main(path, first):
    counts, schemas, kept = {}, {}, {}
    validators = {}
    protobuf = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            schemas[channel.topic] = schema.name
            if channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf", (channel.topic, schema.encoding)
                if schema.id not in decoders:
                    decoders[schema.id] = protobuf.decoder_for("protobuf", schema)
                decoded = decoders[schema.id](message.data)
                assert len(UnknownFieldSet(decoded)) == 0, (channel.topic, "unknown fields")
                value = to_dict(decoded)
            else:
                assert channel.message_encoding == "json", channel.message_encoding
                assert schema.encoding == "jsonschema", schema.encoding
                if schema.id not in validators:
                    body = json.loads(schema.data)
                    jsonschema.validators.validator_for(body).check_schema(body)
                    validators[schema.id] = jsonschema.validators.validator_for(body)(body)
                value = json.loads(message.data)
                validators[schema.id].validate(value)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if counts[channel.topic] <= first:
                kept.setdefault(channel.topic, []).append(as_json(value))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.media_type for a in reader.iter_attachments()}
    print(json.dumps({"messages": sum(counts.values()), "topics": counts, "schemas": schemas,
                      "metadata": sorted(meta), "attachments": attachments, "first": kept}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("path")
    parser.add_argument("--first", type=int, default=3)
    args = parser.parse_args()
    main(args.path, args.first)
