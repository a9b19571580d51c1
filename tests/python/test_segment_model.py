"""surgforge-segment's model files as nnU-Net would read them: model.json describes a PlainConvUNet, and
weights.safetensors holds exactly that network's state dict (nnU-Net's names and PyTorch's shapes).

Pure numpy by default; where torch and dynamic_network_architectures are installed, the weights are
also loaded, strictly, into the real PlainConvUNet.
"""

import json
import pathlib
import struct

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
MODELS = [REPO / "sample-data/models/phantom-v2", REPO / "stages/segment/fixtures/parity"]


def read_safetensors(path):
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    header.pop("__metadata__", None)
    out = {}
    for name, t in header.items():
        assert t["dtype"] == "F32", name
        a, b = t["data_offsets"]
        out[name] = np.frombuffer(raw[8 + n + a : 8 + n + b], dtype="<f4").reshape(t["shape"])
    return out


def expected_state_dict_shapes(arch):
    """PlainConvUNet's state-dict entries (without the `all_modules` / `decoder.encoder` duplicates)."""
    f, k, n = arch["features_per_stage"], arch["kernel_sizes"], len(arch["features_per_stage"])
    c = arch["num_classes"]
    shapes = {}

    def block(prefix, cin, cout, kernel, count):
        for i in range(count):
            shapes[f"{prefix}.convs.{i}.conv.weight"] = [cout, cin if i == 0 else cout, *kernel]
            shapes[f"{prefix}.convs.{i}.conv.bias"] = [cout]
            shapes[f"{prefix}.convs.{i}.norm.weight"] = [cout]
            shapes[f"{prefix}.convs.{i}.norm.bias"] = [cout]

    cin = arch["input_channels"]
    for s in range(n):
        block(f"encoder.stages.{s}.0", cin, f[s], k[s], arch["n_conv_per_stage"][s])
        cin = f[s]
    for d in range(n - 1):
        below, skip, st = f[n - 1 - d], f[n - 2 - d], arch["strides"][n - 1 - d]
        shapes[f"decoder.transpconvs.{d}.weight"] = [below, skip, *st]
        shapes[f"decoder.transpconvs.{d}.bias"] = [skip]
        block(f"decoder.stages.{d}", 2 * skip, skip, k[n - 2 - d], arch["n_conv_per_stage_decoder"][d])
        shapes[f"decoder.seg_layers.{d}.weight"] = [c, skip, 1, 1, 1]
        shapes[f"decoder.seg_layers.{d}.bias"] = [c]
    return shapes


@pytest.mark.parametrize("model_dir", MODELS, ids=lambda p: p.name)
def test_weights_are_a_plain_conv_unet_state_dict(model_dir):
    desc = json.loads((model_dir / "model.json").read_text())
    assert desc["format"] == "surgforge-segment-model"
    assert [l["value"] for l in desc["labels"]][0] == 0
    assert len(desc["labels"]) == desc["architecture"]["num_classes"]
    weights = model_dir / desc["weights"]
    assert weights.stat().st_size <= 5 * 1024 * 1024
    tensors = read_safetensors(weights)
    expected = expected_state_dict_shapes(desc["architecture"])
    assert sorted(tensors) == sorted(expected)
    for name, shape in expected.items():
        assert list(tensors[name].shape) == shape, name
        assert np.isfinite(tensors[name]).all(), name


def test_phantom_model_loads_strictly_into_dynamic_network_architectures():
    torch = pytest.importorskip("torch")
    unet = pytest.importorskip("dynamic_network_architectures.architectures.unet")
    from safetensors.torch import load_file

    model_dir = MODELS[0]
    a = json.loads((model_dir / "model.json").read_text())["architecture"]
    net = unet.PlainConvUNet(
        a["input_channels"], len(a["features_per_stage"]), a["features_per_stage"], torch.nn.Conv3d,
        a["kernel_sizes"], a["strides"], a["n_conv_per_stage"], a["num_classes"], a["n_conv_per_stage_decoder"],
        conv_bias=True, norm_op=torch.nn.InstanceNorm3d, norm_op_kwargs={"eps": 1e-5, "affine": True},
        nonlin=torch.nn.LeakyReLU, nonlin_kwargs={"negative_slope": 0.01, "inplace": True},
    )
    state = load_file(str(model_dir / "weights.safetensors"))
    missing, unexpected = net.load_state_dict(state, strict=False)
    assert not unexpected
    assert all(".all_modules." in m or m.startswith("decoder.encoder.") for m in missing)
