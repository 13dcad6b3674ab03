"""Independent check of an advice MCAP file with the PyPI `mcap` reader: every message's JSON
validates against its channel's JSON Schema. Prints {"messages": n, "topics": {...}}."""
import json
import sys

import jsonschema
from mcap.reader import make_reader


def main(path):
    counts = {}
    validators = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema", schema.encoding
            assert channel.message_encoding == "json", channel.message_encoding
            if schema.id not in validators:
                body = json.loads(schema.data)
                jsonschema.validators.validator_for(body).check_schema(body)
                validators[schema.id] = jsonschema.validators.validator_for(body)(body)
            validators[schema.id].validate(json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.media_type for a in reader.iter_attachments()}
    print(json.dumps({"messages": sum(counts.values()), "topics": counts, "metadata": sorted(meta),
                      "attachments": attachments}))


if __name__ == "__main__":
    main(sys.argv[1])
