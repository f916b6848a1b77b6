"""Reads an MCAP recording with the `mcap` package's own reader (not beamflow's code) and
prints, as JSON: per topic the count, schema name and encoding, message encoding, whether every
payload decodes as CBOR, the publish times against the header stamps, and a digest of the
payloads in order (`sha256`, each prefixed by its length); the metadata and the
attachments; the summary's statistics.

    python mcap_read.py FILE.mcap
"""
import hashlib
import json
import sys

import cbor2
from mcap.reader import make_reader


def main(path):
    topics = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            t = topics.setdefault(
                channel.topic,
                {
                    "count": 0,
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "schema_has_properties": bool(
                        schema and "properties" in json.loads(schema.data or b"{}")
                    ),
                    "message_encoding": channel.message_encoding,
                    "zenoh_key": channel.metadata.get("zenoh_key"),
                    "undecodable": 0,
                    "stamp_is_publish_time": 0,
                    "sequences_in_order": True,
                    "last_sequence": 0,
                    "publish_times": [],
                    "sha256": hashlib.sha256(),
                },
            )
            t["count"] += 1
            t["sha256"].update(len(message.data).to_bytes(8, "little") + message.data)
            try:
                value = cbor2.loads(message.data)
            except Exception:
                t["undecodable"] += 1
                continue
            stamp = value.get("header", {}).get("stamp_ns") if isinstance(value, dict) else None
            if stamp == message.publish_time:
                t["stamp_is_publish_time"] += 1
            if message.sequence != t["last_sequence"] + 1:
                t["sequences_in_order"] = False
            t["last_sequence"] = message.sequence
            if len(t["publish_times"]) < 5:
                t["publish_times"].append(message.publish_time)
        f.seek(0)
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        f.seek(0)
        attachments = {a.name: a.data.decode("utf-8", "replace") for a in make_reader(f).iter_attachments()}
    for t in topics.values():
        t["sha256"] = t["sha256"].hexdigest()
    stats = summary.statistics
    print(
        json.dumps(
            {
                "topics": topics,
                "metadata": metadata,
                "attachments": attachments,
                "statistics": {
                    "message_count": stats.message_count,
                    "channel_count": stats.channel_count,
                    "schema_count": stats.schema_count,
                    "chunk_count": stats.chunk_count,
                },
                "chunk_indexes": len(summary.chunk_indexes),
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
