"""Reads `.rrd` files back with the Rerun SDK and prints, as one JSON object, the last value
logged on the `sim_time` timeline of each scalar entity under the given prefixes, and its
number of rows:

    {"/plant/state/position/theta1": {"sim_time_ns": 5000000000, "value": 0.12, "rows": 251}}

usage: python rrd_last.py FILE.rrd[,PART2.rrd,...] PREFIX [PREFIX ...]
"""

import json
import sys

import pyarrow as pa
import rerun.experimental as rx


def main() -> None:
    files, prefixes = sys.argv[1].split(","), sys.argv[2:]
    last: dict[str, dict] = {}
    for path in files:
        for chunk in rx.RrdReader(path).stream():
            entity = chunk.entity_path
            if chunk.is_static or not any(entity.startswith(p) for p in prefixes):
                continue
            batch = chunk.to_record_batch()
            names = batch.schema.names
            scalar = next((n for n in names if n.endswith("Scalars:scalars")), None)
            if "sim_time" not in names or scalar is None:
                continue
            times = batch.column("sim_time").cast(pa.int64()).to_pylist()
            values = batch.column(scalar).to_pylist()
            entry = last.setdefault(entity, {"sim_time_ns": -1, "value": None, "rows": 0})
            entry["rows"] += len(times)
            for t, v in zip(times, values):
                if t is not None and v and t >= entry["sim_time_ns"]:
                    entry["sim_time_ns"] = t
                    entry["value"] = v[0]
    json.dump(last, sys.stdout)


if __name__ == "__main__":
    main()
