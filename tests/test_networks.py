"""Networks: torchvision-compatible ResNet18, ImageNet loading, DepthNet and PoseNet shapes/switches."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from net_fixtures import fake_imagenet_state, torchvision_resnet18_shapes

from selfodom_model.networks import DepthNet, PoseNet, ResNet18, ResNetEncoder, load_imagenet_weights
from selfodom_model.networks.depthnet import disp_to_depth
from selfodom_model.networks.resnet import ImageNetWeightsError

H, W = 64, 192


def test_resnet18_has_torchvision_keys_and_shapes():
    model = ResNet18()
    want = torchvision_resnet18_shapes()
    got = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert got == want
    assert len(want) == 122
    assert sum(p.numel() for p in model.parameters()) == 11_689_512  # torchvision resnet18
    sd = fake_imagenet_state()
    model.load_state_dict(sd, strict=True)
    got_var = model.layer3[0].downsample[1].running_var
    torch.testing.assert_close(got_var, sd["layer3.0.downsample.1.running_var"])
    assert model(torch.rand(1, 3, 64, 64)).shape == (1, 1000)


def test_load_imagenet_weights_six_channels_repeats_and_halves_conv1(tmp_path):
    sd = fake_imagenet_state(1)
    path = tmp_path / "resnet18.pth"
    torch.save(sd, path)
    rgb = load_imagenet_weights(ResNet18(3, num_classes=None), path).eval()
    pair = load_imagenet_weights(ResNet18(6, num_classes=None), path, 6).eval()
    torch.testing.assert_close(pair.conv1.weight, torch.cat([sd["conv1.weight"]] * 2, 1) / 2)
    torch.testing.assert_close(pair.layer4[1].conv2.weight, sd["layer4.1.conv2.weight"])
    x = torch.rand(1, 3, 32, 64)
    with torch.no_grad():  # a pair of identical images responds like the RGB network
        for a, b in zip(rgb.features(x), pair.features(torch.cat([x, x], 1)), strict=True):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    grey = load_imagenet_weights(ResNet18(1, num_classes=None), path)
    torch.testing.assert_close(grey.conv1.weight, sd["conv1.weight"].sum(1, keepdim=True))
    enc = ResNetEncoder(6, imagenet_weights=path)
    torch.testing.assert_close(enc.encoder.conv1.weight, pair.conv1.weight)


def test_load_imagenet_weights_bad_files_name_the_file(tmp_path):
    with pytest.raises(ImageNetWeightsError, match="not found"):
        load_imagenet_weights(ResNet18(), tmp_path / "missing.pth")
    bad = tmp_path / "bad.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "bn1.weight": torch.zeros(64)}, bad)
    with pytest.raises(ImageNetWeightsError, match=r"bad\.pth: not a resnet18 state dict"):
        load_imagenet_weights(ResNet18(), bad)
    junk = tmp_path / "junk.pth"
    junk.write_text("hello")
    with pytest.raises(ImageNetWeightsError, match="junk.pth"):
        load_imagenet_weights(ResNet18(), junk)


def test_encoder_normalises_inside_and_returns_five_scales():
    enc = ResNetEncoder(3).eval()
    x = torch.rand(2, 3, H, W)
    feats = enc(x)
    assert [tuple(f.shape) for f in feats] == [
        (2, 64, 32, 96),
        (2, 64, 16, 48),
        (2, 128, 8, 24),
        (2, 256, 4, 12),
        (2, 512, 2, 6),
    ]
    ref = enc.encoder.features((x - 0.45) / 0.225)
    torch.testing.assert_close(feats[4], ref[4])


def test_disp_to_depth_endpoints():
    s, d = disp_to_depth(torch.tensor([0.0, 1.0]), 0.1, 100.0)
    torch.testing.assert_close(d, torch.tensor([100.0, 0.1]))
    torch.testing.assert_close(s, 1 / d)


def test_depthnet_shapes_range_and_disparity():
    net = DepthNet(min_depth=0.5, max_depth=80.0, num_scales=4).eval()
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        depth = net(x)
        ms = net.forward_multiscale(x)
        disp = net.forward_disp(x)
    assert depth.shape == (1, 1, H, W)
    assert [tuple(d.shape) for d in ms] == [(1, 1, H >> s, W >> s) for s in range(4)]
    assert float(depth.min()) >= 0.5 and float(depth.max()) <= 80.0
    torch.testing.assert_close(disp, 1 / depth)
    with torch.no_grad():
        assert net(torch.rand(1, 3, 66, 70)).shape == (1, 1, 66, 70)  # sides not multiples of 32
    with pytest.raises(ValueError):
        DepthNet(min_depth=10, max_depth=1)


def test_depthnet_gradient_reaches_every_parameter():
    net = DepthNet()  # default: one output scale, so no parameter is unused (DDP-safe)
    assert len(net.dispconv) == 1
    net(torch.rand(2, 3, 64, 64)).mean().backward()
    no_grad = [k for k, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert no_grad == []


CONFIGS = {
    "full": dict(),
    "no_imu": dict(use_imu=False),
    "no_lstm": dict(use_lstm=False),
    "no_attention": dict(use_attention=False),
    "unidirectional": dict(bidirectional=False),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_posenet_shapes_for_windows_and_switches(name):
    torch.manual_seed(0)
    net = PoseNet(hidden=32, **CONFIGS[name]).eval()
    for n in (3, 5, 7):
        images = torch.rand(1, n, 3, H, W) if (n == 3 and name == "full") else torch.rand(1, n, 3, 32, 64)
        imu = torch.randn(images.shape[0], n - 1, 11, 6)
        with torch.no_grad():
            out = net(images, imu if net.use_imu else None)
        assert out.shape == (images.shape[0], n - 1, 6)
        assert float(out.abs().max()) < 0.05  # small output scale at init
    if net.use_imu:
        with pytest.raises(ValueError, match="imu is None"):
            net(images)
    assert (net.attention is not None) == (name != "no_attention")
    assert (net.imu_encoder is not None) == (name != "no_imu")


def test_posenet_default_is_bidirectional_2048_and_imu_encoder_spec():
    net = PoseNet()
    assert net.pose_lstm.hidden_size == 1024 and net.pose_lstm.bidirectional
    assert net.head.in_features == 2048
    lstm = net.imu_encoder
    assert (lstm.input_size, lstm.hidden_size, lstm.num_layers, lstm.bidirectional) == (6, 128, 2, True)
    assert net.visual_fc.out_features == 128 and net.visual_encoder.encoder.conv1.in_channels == 6
    assert net.attention.in_features == 384 == net.attention.out_features
    assert net.dropout.p == pytest.approx(0.2)


def test_posenet_bidirectional_sees_the_future_unidirectional_does_not():
    torch.manual_seed(0)
    images = torch.rand(1, 5, 3, 32, 64)
    later = images.clone()
    later[:, -1] = torch.rand(3, 32, 64)
    imu = torch.randn(1, 4, 11, 6)
    for bidir in (True, False):
        net = PoseNet(hidden=16, bidirectional=bidir).eval()
        with torch.no_grad():
            a, b = net(images, imu), net(later, imu)
        assert not torch.allclose(a[:, -1], b[:, -1])  # the last interval changed
        assert torch.allclose(a[:, 0], b[:, 0]) != bidir


def test_posenet_uses_imu_only_when_enabled_and_gradients_flow():
    torch.manual_seed(0)
    images = torch.rand(2, 3, 3, 32, 32)
    imu = torch.randn(2, 2, 11, 6)
    vio = PoseNet(hidden=16).eval()
    vo = PoseNet(hidden=16, use_imu=False).eval()
    with torch.no_grad():
        assert not torch.allclose(vio(images, imu), vio(images, imu + 1.0))
        torch.testing.assert_close(vo(images, imu), vo(images, imu + 1.0))
        torch.testing.assert_close(vo(images, None), vo(images, imu))
    vio.train()
    vio(images, imu).pow(2).sum().backward()
    no_grad = [k for k, p in vio.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    # a_i = BiLSTM output at the last sample: there the reverse direction of layer 2 takes its first step
    # (h = 0), so its recurrent weights get an exact-zero gradient (still in the graph: DDP-safe).
    assert no_grad == ["imu_encoder.weight_hh_l1_reverse"]
    vio.set_imu_normalization([0.0] * 6, [1.0] * 6)
    assert "imu_std" in vio.state_dict() and float(vio.imu_std[0]) == 1.0
    with pytest.raises(ValueError):
        vio.set_imu_normalization([0.0] * 6, [0.0] * 6)


def test_model_package_does_not_import_readers():
    code = (
        "import sys, selfodom_model.networks, selfodom_model.geometry, selfodom_model.losses, "
        "selfodom_model.training.export; "
        "bad = [m for m in ('pykitti', 'h5py', 'open3d', 'cv2') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


# ------------------------------------------------------------------------------------- the house rule
DATA_SIDE_ALLOWED = ("selfodom_data.shards", "selfodom_data.geometry", "selfodom_data.cpus")
READERS = ("pykitti", "h5py", "open3d", "cv2")


def forbidden_imports(source: str, where: str = "<source>") -> list[str]:
    """Imports in ``source`` that break the house rule: any reader library, or anything of the data side
    other than ``selfodom_data.shards``, ``selfodom_data.geometry`` (and their submodules) and
    ``selfodom_data.cpus``."""
    bad = []
    for node in ast.walk(ast.parse(source, filename=where)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = (
                [f"{node.module}.{a.name}" for a in node.names]
                if node.module == "selfodom_data"
                else [node.module]
            )
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            data_ok = top != "selfodom_data" or any(
                name == a or name.startswith(a + ".") for a in DATA_SIDE_ALLOWED
            )
            if top in READERS or not data_ok:
                bad.append(f"{where}:{node.lineno}: {name}")
    return bad


def test_forbidden_imports_checker():
    ok = (
        "from selfodom_data.shards import ShardStore\nimport selfodom_data.geometry as g\n"
        "from selfodom_data import geometry, shards\nfrom selfodom_data.geometry.se3 import inverse\n"
        "from . import losses\n"
    )
    assert forbidden_imports(ok) == []
    bad = (
        "import selfodom_data\nfrom selfodom_data.kitti import x\nfrom selfodom_data import labels\n"
        "def f():\n    import cv2\n    from selfodom_data.shards_extra import y\n"
    )
    assert [b.split(": ")[1] for b in forbidden_imports(bad)] == [
        "selfodom_data",
        "selfodom_data.kitti",
        "selfodom_data.labels",
        "cv2",
        "selfodom_data.shards_extra",
    ]


def test_model_wing_imports_only_shards_and_geometry_from_the_data_side():
    """Every module of selfodom_model (parsed, not imported: lazy imports inside functions count too)."""
    import selfodom_model

    root = Path(selfodom_model.__file__).resolve().parent
    modules = sorted(root.rglob("*.py"))
    assert len(modules) > 20
    bad = [b for p in modules for b in forbidden_imports(p.read_text(), str(p.relative_to(root.parent)))]
    assert bad == []


def _cpu_bf16_lstm() -> bool:
    """Whether this CPU's oneDNN runs an LSTM under bf16 autocast (some AMD CPUs have no such primitive)."""
    try:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            torch.nn.LSTM(4, 4, batch_first=True)(torch.randn(1, 2, 4))
    except RuntimeError:
        return False
    return True


def test_pose_tail_is_float32_under_bf16_autocast():
    """Under (CPU) bf16 autocast the encoders run in bf16, the pose LSTM and head in float32: the pose is
    float32 and equals the float32 tail on the same fused features to 1e-6 (a bf16 tail differs). Where this
    CPU has no bf16 LSTM (some AMD CPUs' oneDNN), the VO PoseNet (no IMU LSTM) checks the float32 tail."""
    bf16_lstm = _cpu_bf16_lstm()
    torch.manual_seed(0)
    net = PoseNet(use_imu=bf16_lstm, hidden=64, init_scale=1.0).eval()
    x, imu = torch.rand(2, 4, 3, 32, 64), (torch.randn(2, 3, 5, 6) if bf16_lstm else None)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        pose = net(x, imu)
        feat = net.features(x, imu)
        bf16_tail = net.pose_from_features(feat, 2, 4) if bf16_lstm else None
    assert feat.dtype == torch.bfloat16 and pose.dtype == torch.float32
    with torch.no_grad():
        fp32_tail = net.pose_from_features(feat.float(), 2, 4)
    torch.testing.assert_close(pose, fp32_tail, atol=1e-6, rtol=0)
    if bf16_tail is not None:
        assert bf16_tail.dtype == torch.bfloat16
        assert (bf16_tail.float() - fp32_tail).abs().max() > 1e-4  # what the float32 tail avoids
