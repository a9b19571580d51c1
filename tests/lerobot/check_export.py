"""Loads a surgforge LeRobot export with LeRobot itself and compares it with the dataset's shards.

    <lerobot venv>/bin/python tests/lerobot/check_export.py --export DIR --dataset VERSION_DIR [--video]

Checks: `LeRobotDataset(repo_id, root=DIR)` opens offline; every frame's observation.state, action and
index agree with the shards (matched by patient/episode through meta/episodes' surgforge/* columns);
colour images decode to the shards' PNG pixels (exactly for parquet images, within the codec's error
for video); depth equals the shards' millimetres (parquet) or LeRobot 0.6's dequantised codes (video);
delta timestamps for a window of 10 give the neighbouring frames with padding at episode ends; a
DataLoader pass covers every frame once. Prints one JSON line with the figures; exits 1 on a mismatch.
"""

import argparse
import io
import json
import os
import pathlib
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pyarrow.parquet as pq
import torch
from PIL import Image


def shard_frames(version_dir: pathlib.Path):
    """(patient, episode_id, frame_index) -> (state, action, color PNG, depth PNG or None)."""
    out = {}
    for f in sorted((version_dir / "data").glob("*/*.parquet")):
        t = pq.read_table(f).to_pydict()
        for i in range(len(t["index"])):
            key = (t["patient_id"][i], t["episode_id"][i], t["frame_index"][i])
            d = t["observation.depth"][i]
            out[key] = (t["observation.state"][i], t["action"][i], t["observation.image"][i]["bytes"], d["bytes"] if d else None)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--export", type=pathlib.Path, required=True)
    ap.add_argument("--dataset", type=pathlib.Path, required=True)
    ap.add_argument("--video", action="store_true", help="the export holds MP4 video")
    args = ap.parse_args()
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("surgforge/export", root=args.export)
    info = json.loads((args.export / "meta/info.json").read_text())
    eps = pq.read_table(next((args.export / "meta/episodes").glob("*/*.parquet"))).to_pydict()
    ep_key = {e: (p, i) for e, p, i in zip(eps["episode_index"], eps["surgforge/patient_id"], eps["surgforge/episode_id"])}
    frames = shard_frames(args.dataset)
    problems = []
    assert len(ds) == info["total_frames"] == len(frames), (len(ds), info["total_frames"], len(frames))
    assert ds.num_episodes == info["total_episodes"]
    has_depth = "observation.images.depth" in info["features"]
    color_err = 0.0
    depth_err = 0.0
    if has_depth and args.video:
        v = info["features"]["observation.images.depth"]["info"]
        lo, hi, shift = (v["video.depth_min"] * 1000, v["video.depth_max"] * 1000, v["video.shift"] * 1000)
    for i in range(len(ds)):
        item = ds[i]
        e = int(item["episode_index"])
        f = int(item["frame_index"])
        if int(item["index"]) != i:
            problems.append(f"frame {i}: index {int(item['index'])}")
        state, action, color, depth = frames[(*ep_key[e], f)]
        if not np.array_equal(item["observation.state"].numpy(), np.asarray(state, np.float32)):
            problems.append(f"frame {i}: observation.state differs")
        if not np.array_equal(item["action"].numpy(), np.asarray(action, np.float32)):
            problems.append(f"frame {i}: action differs")
        if abs(float(item["timestamp"]) - f / info["fps"]) > 1e-4:
            problems.append(f"frame {i}: timestamp {float(item['timestamp'])}")
        want = np.asarray(Image.open(io.BytesIO(color)).convert("RGB"), np.float32).transpose(2, 0, 1) / 255.0
        got = item["observation.images.color"].numpy()
        if got.shape != want.shape:
            problems.append(f"frame {i}: colour shape {got.shape} vs {want.shape}")
            continue
        err = float(np.abs(got - want).mean())
        color_err = max(color_err, err)
        if not args.video and err != 0.0:
            problems.append(f"frame {i}: colour differs ({err})")
        if has_depth:
            mm = np.asarray(Image.open(io.BytesIO(depth)), np.float64)
            if args.video:
                continue  # LeRobot 0.4 decodes every video as RGB; depth videos are checked with pyav below
            d = item["observation.images.depth"].numpy().astype(np.float64)[0]
            depth_err = max(depth_err, float(np.abs(d - mm).max()))
    if has_depth and not args.video and depth_err != 0.0:
        problems.append(f"depth differs by up to {depth_err} mm")
    if args.video and color_err > 0.08:
        problems.append(f"video colour mean abs error {color_err} > 0.08")

    # Depth videos as LeRobot 0.6 reads them: gray12le codes through pyav, dequantised.
    if has_depth and args.video:
        import av

        v = info["features"]["observation.images.depth"]["info"]
        l0, l1 = np.log(lo + shift), np.log(hi + shift)
        for e in range(ds.num_episodes):
            row = {k: eps[k][e] for k in eps}
            path = args.export / info["video_path"].format(
                video_key="observation.images.depth",
                chunk_index=row["videos/observation.images.depth/chunk_index"],
                file_index=row["videos/observation.images.depth/file_index"],
            )
            with av.open(str(path)) as c:
                codes = [fr.to_ndarray(format="gray12le") for fr in c.decode(video=0)]
            start = round(row["videos/observation.images.depth/from_timestamp"] * info["fps"])
            for f in range(row["length"]):
                q = codes[start + f].astype(np.float64) / 4095.0
                back = np.clip(np.exp(q * (l1 - l0) + l0) - shift, lo, hi)
                mm = np.asarray(Image.open(io.BytesIO(frames[(*ep_key[e], f)][3])), np.float64)
                valid = mm > 0
                rel = np.abs(back - np.clip(mm, lo, hi))[valid] / (mm[valid] + shift)
                depth_err = max(depth_err, float(np.median(rel)) if rel.size else 0.0)
        if depth_err > 0.01:
            problems.append(f"depth video median relative error {depth_err} > 1 %")

    # A window of 10 frames of state ahead, as policies ask for actions.
    fps = info["fps"]
    wds = LeRobotDataset("surgforge/export", root=args.export, delta_timestamps={"observation.state": [k / fps for k in range(10)]})
    padded = 0
    for i in range(len(wds)):
        item = wds[i]
        win = item["observation.state"]
        if win.shape != (10, 16):
            problems.append(f"window shape {tuple(win.shape)}")
            break
        pad = item["observation.state_is_pad"]
        padded += int(pad.sum())
        e, f = int(item["episode_index"]), int(item["frame_index"])
        length = eps["length"][e]
        for k in range(10):
            src = min(f + k, length - 1)
            if bool(pad[k]) != (f + k >= length) or not np.array_equal(win[k].numpy(), np.asarray(frames[(*ep_key[e], src)][0], np.float32)):
                problems.append(f"window at frame {i}, offset {k} wrong")
                break
    loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=True, num_workers=0)
    seen = torch.cat([b["index"] for b in loader])
    if sorted(seen.tolist()) != list(range(len(ds))):
        problems.append("the DataLoader pass does not cover every frame once")
    print(json.dumps({"lerobot": lerobot.__version__, "frames": len(ds), "episodes": ds.num_episodes, "depth": has_depth,
                      "video": args.video, "max_color_mean_abs_error": color_err, "depth_error": depth_err,
                      "padded_window_entries": padded, "problems": problems[:10]}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
