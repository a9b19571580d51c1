#!/usr/bin/env python3
"""`pipeline segment` on an imported nnU-Net model against nnunetv2's `nnUNetPredictor`, same CT, same
weights, same CPU threads, alternating rounds in one run.

    python stages/segment/benches/nnunet_vs_predictor.py [--rounds 3] [--threads 2] [--mirroring]
        [--pipeline target/release/pipeline] [--work /tmp/nnunet-bench]

Needs nnunetv2 and torch (pip install nnunetv2) and a built `pipeline`. Builds, once, an nnU-Net result
folder of the default 3d_fullres PlainConvUNet shape (features 32-64-128-256-320, 5 stages, patch
48×112×112, KiTS-style regions, random weights, a checkpoint as nnU-Net's trainer saves it) and a
64×176×176 int16 CT at the configuration's spacing; imports it with `pipeline segmenter import-nnunet`;
then per round times nnUNetPredictor (initialise from the folder, predict, write the labels; in this
process, so Python's start-up is not counted against it) and `pipeline segment` (a new process: start,
read, segment, write). Prints the medians, their ratio, the load, and how many voxels the two label
maps differ in; `--json` for the figures alone.
"""

import argparse
import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

import nibabel as nib
import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "fixtures"))
import make_nnunet as fx  # noqa: E402

SPACING = [1.5, 0.8, 0.8]
CT_XYZ = (176, 176, 64)


def config():
    c = fx.conv3d_config("dynamic_network_architectures.architectures.unet.PlainConvUNet", {
        "n_stages": 5, "features_per_stage": [32, 64, 128, 256, 320], **fx.COMMON,
        "kernel_sizes": [[1, 3, 3], [3, 3, 3], [3, 3, 3], [3, 3, 3], [3, 3, 3]],
        "strides": [[1, 1, 1], [1, 2, 2], [2, 2, 2], [2, 2, 2], [2, 2, 2]],
        "n_conv_per_stage": [2, 2, 2, 2, 2], "n_conv_per_stage_decoder": [2, 2, 2, 2], "conv_bias": True,
    })
    c["patch_size"] = [48, 112, 112]
    c["spacing"] = SPACING
    return c


def build(work):
    from nnunetv2.training.nnUNetTrainer.nnUNetTrainer import nnUNetTrainer
    from nnunetv2.utilities.plans_handling.plans_handler import PlansManager

    folder = os.path.join(work, "Dataset990_Bench", "nnUNetTrainer__nnUNetPlans__3d_fullres")
    ct = os.path.join(work, "ct.nii.gz")
    if os.path.isfile(os.path.join(folder, "fold_0", "checkpoint_final.pth")) and os.path.isfile(ct):
        return folder, ct
    d = {"name": "Dataset990_Bench", "plans_name": "nnUNetPlans", "configurations": {"3d_fullres": config()},
         "dataset": fx.DATASETS[0]["dataset"]}
    plans = fx.plans_of(d)
    os.makedirs(os.path.join(folder, "fold_0"), exist_ok=True)
    for name, value in [("plans.json", plans), ("dataset.json", d["dataset"])]:
        with open(os.path.join(folder, name), "w") as f:
            json.dump(value, f, indent=4)
    pm = PlansManager(plans)
    cm = pm.get_configuration("3d_fullres")
    torch.manual_seed(990)
    net = nnUNetTrainer.build_network_architecture(
        cm.network_arch_class_name, cm.network_arch_init_kwargs, cm.network_arch_init_kwargs_req_import, 1,
        pm.get_label_manager(d["dataset"]).num_segmentation_heads, enable_deep_supervision=True)
    ckpt = fx.checkpoint_of(net, plans, d["dataset"], 0, 990)
    ckpt["optimizer_state"] = None  # a smaller file; the importer does not read it
    torch.save(ckpt, os.path.join(folder, "fold_0", "checkpoint_final.pth"))
    rng = np.random.default_rng(3)
    x, y, z = np.meshgrid(*[np.arange(n) for n in CT_XYZ], indexing="ij")
    vol = np.full(CT_XYZ, -1000.0)
    vol[((x - 88) / 80.0) ** 2 + ((y - 88) / 70.0) ** 2 < 1] = 40.0
    for cx in (50, 126):
        vol[((x - cx) / 22.0) ** 2 + ((y - 88) / 26.0) ** 2 + ((z - 32) / 18.0) ** 2 < 1] = 160.0
    vol = np.round(vol + rng.normal(0, 15, CT_XYZ)).astype(np.int16)
    vol[vol == 0] = 1
    affine = np.diag([SPACING[2], SPACING[1], SPACING[0], 1.0])
    img = nib.Nifti1Image(vol, affine)
    img.set_qform(affine, 1)
    img.set_sform(affine, 1)
    nib.save(img, ct)
    return folder, ct


def nnunet_round(folder, ct, out, mirroring):
    from nnunetv2.inference.predict_from_raw_data import nnUNetPredictor

    t = time.perf_counter()
    # nnU-Net prints its progress on stdout, which --json keeps for the figures.
    with contextlib.redirect_stdout(sys.stderr):
        return _nnunet_round(folder, ct, out, mirroring, t)


def _nnunet_round(folder, ct, out, mirroring, t):
    from nnunetv2.inference.predict_from_raw_data import nnUNetPredictor

    p = nnUNetPredictor(tile_step_size=0.5, use_gaussian=True, use_mirroring=mirroring,
                        perform_everything_on_device=False, device=torch.device("cpu"), verbose=False,
                        allow_tqdm=False)
    p.initialize_from_trained_model_folder(folder, use_folds=(0,))
    p.predict_from_files_sequential([[ct]], [out], save_probabilities=False, overwrite=True,
                                    folder_with_segs_from_prev_stage=None)
    return time.perf_counter() - t


def ours_round(pipeline, model, ct, out, mirroring, threads):
    args = [pipeline, "segment", "--ct", ct, "--model", model, "--out", out, "--json"]
    if mirroring:
        args.append("--mirroring")
    env = {**os.environ, "RAYON_NUM_THREADS": str(threads)}
    t = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--mirroring", action="store_true")
    ap.add_argument("--pipeline", default=os.path.join(HERE, "..", "..", "..", "target", "release", "pipeline"))
    ap.add_argument("--work", default="/tmp/nnunet-bench")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    for k in ("nnUNet_raw", "nnUNet_preprocessed", "nnUNet_results"):
        os.environ.setdefault(k, os.path.join(a.work, k))
    torch.set_num_threads(a.threads)
    os.makedirs(a.work, exist_ok=True)
    folder, ct = build(a.work)
    model = os.path.join(a.work, "model")
    subprocess.run([a.pipeline, "segmenter", "import-nnunet", folder, "--out", model, "--json"], check=True,
                   stdout=subprocess.DEVNULL)
    scratch = os.path.join(a.work, "nnunet-out")
    os.makedirs(scratch, exist_ok=True)
    theirs, ours = [], []
    for r in range(a.rounds):
        for who in (("nnunet", "ours") if r % 2 == 0 else ("ours", "nnunet")):
            if who == "nnunet":
                theirs.append(nnunet_round(folder, ct, os.path.join(scratch, "seg"), a.mirroring))
            else:
                ours.append(ours_round(a.pipeline, model, ct, os.path.join(a.work, "ours.nii.gz"), a.mirroring,
                                       a.threads))
        print(f"round {r}: nnUNetPredictor {theirs[-1]:.2f} s, pipeline segment {ours[-1]:.2f} s, "
              f"load {os.getloadavg()[0]:.2f}", file=sys.stderr)
    a_lab = np.asarray(nib.load(os.path.join(scratch, "seg.nii.gz")).dataobj)
    b_lab = np.asarray(nib.load(os.path.join(a.work, "ours.nii.gz")).dataobj)
    result = {
        "threads": a.threads, "mirroring": a.mirroring, "rounds": a.rounds,
        "nnunet_s": theirs, "ours_s": ours,
        "nnunet_median_s": statistics.median(theirs), "ours_median_s": statistics.median(ours),
        "speedup": statistics.median(theirs) / statistics.median(ours),
        "voxels": int(a_lab.size), "voxels_differing": int((a_lab != b_lab).sum()),
        "load": os.getloadavg(), "torch": torch.__version__,
    }
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"nnUNetPredictor {result['nnunet_median_s']:.2f} s, pipeline segment {result['ours_median_s']:.2f} s "
              f"(medians of {a.rounds}, {a.threads} threads): {result['speedup']:.2f}x; labels differ at "
              f"{result['voxels_differing']} of {result['voxels']} voxels")
    shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
