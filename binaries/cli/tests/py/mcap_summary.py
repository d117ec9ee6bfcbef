"""Reads an MCAP file with the official Python `mcap` package and prints what it holds as JSON.

Used by tests/recording.rs as a reader independent of dressflow's own.

    mcap_summary.py FILE            seeking reader: summary section + every message
    mcap_summary.py FILE --stream   non-seeking reader, as far as the file reads (killed files)
    mcap_summary.py FILE --validate also parse every message as JSON and validate it
                                    against its channel's jsonschema ("invalid": per topic,
                                    how many were not and the first reason), and say per
                                    schema why Foxglove's reader would refuse it
                                    ("unreadable", see foxglove_schema.py)
"""
import json
import sys
from collections import Counter

from mcap.reader import NonSeekingReader, make_reader


def main():
    path = sys.argv[1]
    stream = "--stream" in sys.argv
    validate = "--validate" in sys.argv
    out = {"channels": {}, "counts": Counter(), "metadata": {}, "error": None, "validated": 0,
           "invalid": {}, "unreadable": {}}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True) if stream else make_reader(f)
        if not stream:
            summary = reader.get_summary()
            out["statistics"] = {
                summary.channels[cid].topic: n
                for cid, n in summary.statistics.channel_message_counts.items()
            }
            out["chunks"] = summary.statistics.chunk_count
            for m in reader.iter_metadata():
                out["metadata"][m.name] = dict(m.metadata)
        validators = {}
        try:
            # In file order: log-time order would make the stream reader read to the end
            # before yielding anything, and a killed file has no end.
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                out["channels"][channel.topic] = {
                    "schema_name": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                }
                out["counts"][channel.topic] += 1
                if validate:
                    error = check(validators, out["unreadable"], schema, message.data)
                    out["validated"] += 1
                    if error is not None:
                        n, first = out["invalid"].get(channel.topic, (0, error))
                        out["invalid"][channel.topic] = (n + 1, first)
        except Exception as e:  # a killed recording ends inside a chunk
            out["error"] = f"{type(e).__name__}: {e}"
    print(json.dumps(out))


def check(validators, unreadable, schema, data):
    """Why the message `data` is not valid against `schema`, None if it is."""
    import jsonschema

    import foxglove_schema

    v = validators.get(schema.id)
    if v is None:
        doc = json.loads(schema.data)
        unreadable[schema.name] = foxglove_schema.problems(doc)
        jsonschema.Draft202012Validator.check_schema(doc)
        v = validators[schema.id] = jsonschema.Draft202012Validator(doc)
    error = jsonschema.exceptions.best_match(v.iter_errors(json.loads(data)))
    return None if error is None else f"{error.json_path}: {error.message}"


if __name__ == "__main__":
    main()
