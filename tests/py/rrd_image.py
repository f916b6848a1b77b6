"""Reads `.rrd` files back with the Rerun SDK and writes the last image logged on the
`sim_time` timeline at ENTITY as a binary PGM (P5), for a test to compare pixel by pixel.

usage: python rrd_image.py FILE.rrd[,PART2.rrd,...] ENTITY OUT.pgm
Prints {"width": .., "height": .., "sim_time_ns": .., "images": N}.
"""

import json
import sys

import pyarrow as pa
import rerun.experimental as rx


def main() -> int:
    files, entity, out = sys.argv[1].split(","), sys.argv[2], sys.argv[3]
    best = None  # (sim_time_ns, width, height, pixels)
    images = 0
    for path in files:
        for chunk in rx.RrdReader(path).stream():
            if chunk.entity_path != entity or chunk.is_static:
                continue
            batch = chunk.to_record_batch()
            if "sim_time" not in batch.schema.names or "Image:buffer" not in batch.schema.names:
                continue
            times = batch.column("sim_time").cast(pa.int64()).to_pylist()
            buffers = batch.column("Image:buffer").to_pylist()
            formats = batch.column("Image:format").to_pylist()
            for t, buf, fmt in zip(times, buffers, formats):
                if t is None or not buf or not fmt:
                    continue
                images += 1
                if best is None or t >= best[0]:
                    best = (t, fmt[0]["width"], fmt[0]["height"], buf[0])
    if best is None:
        print(json.dumps({"error": f"no image at {entity}"}))
        return 1
    t, w, h, pixels = best
    with open(out, "wb") as f:
        f.write(f"P5\n{w} {h}\n255\n".encode())
        f.write(bytes(pixels))
    print(json.dumps({"width": w, "height": h, "sim_time_ns": t, "images": images}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
