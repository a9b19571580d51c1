"""The Python converter a user would write instead of `pipeline demos`: read the bag with rosbags,
turn each colour and depth image into a numpy array, write colour PNG and 16-bit depth PNG with
Pillow (its default compression, or --level N), one folder per recording. Prints frames/s as JSON.

    python ingest_peer.py BAG OUT [--level N]

It does less than our ingestion (no tool-state interpolation, no validation, no report), so the
comparison favours it."""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from PIL import Image as PImage
from rosbags.highlevel import AnyReader

COLOR, DEPTH = "/camera/color/image_raw", "/camera/depth/image_raw"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--level", type=int, default=None, help="Pillow compress_level (default: Pillow's, 6)")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    kw = {} if a.level is None else {"compress_level": a.level}
    t = time.perf_counter()
    frames = 0
    with AnyReader([a.bag]) as r:
        conns = [c for c in r.connections if c.topic in (COLOR, DEPTH)]
        for c, stamp, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            if m.encoding == "rgb8":
                img = np.frombuffer(m.data, np.uint8).reshape(m.height, m.width, 3)
                PImage.fromarray(img).save(a.out / f"color_{stamp}.png", **kw)
                frames += 1
            elif m.encoding == "16UC1":
                img = np.frombuffer(m.data, np.uint16).reshape(m.height, m.width)
                PImage.fromarray(img).save(a.out / f"depth_{stamp}.png", **kw)
    dt = time.perf_counter() - t
    print(json.dumps({"frames": frames, "seconds": dt, "fps": frames / dt}))


if __name__ == "__main__":
    main()
