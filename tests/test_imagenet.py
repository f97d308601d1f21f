"""ImageNet weights for both encoders: the torch.hub cache route (hash checked), a local file, the offline
error, ``none``; and through the trainer (``imagenet_weights=auto``). Nothing is downloaded."""

from __future__ import annotations

import hashlib
import logging

import pytest
import torch
from net_fixtures import fake_imagenet_state
from synthetic_shards import make_shards

from selfodom_model.networks.resnet import ImageNetWeightsError, adapt_conv1
from selfodom_model.training import Config, train
from selfodom_model.training import imagenet as im


def _cached_fake(tmp_path) -> tuple[str, dict[str, torch.Tensor]]:
    """A fake torchvision state dict in the (empty, per-test) torch.hub cache, named by its own sha256
    prefix the way torchvision names its files; returns the URL that names it and the state dict."""
    sd = fake_imagenet_state(3)
    tmp = tmp_path / "w.pth"
    torch.save(sd, tmp)
    sha = hashlib.sha256(tmp.read_bytes()).hexdigest()[:8]
    url = f"https://download.example/models/resnet18-{sha}.pth"
    dst = im.imagenet_cache_path(url)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp.rename(dst)
    return url, sd


def test_auto_uses_the_hash_checked_cache(tmp_path):
    url, _ = _cached_fake(tmp_path)
    path = im.resolve_imagenet_weights("auto", url)
    assert path == im.imagenet_cache_path(url) and str(path).startswith(str(torch.hub.get_dir()))
    path.write_bytes(path.read_bytes() + b"x")  # a corrupted cached file is refused, not used
    with pytest.raises(ImageNetWeightsError, match="does not match the published"):
        im.resolve_imagenet_weights("auto", url)


def test_auto_offline_without_cache_names_url_cache_and_alternative():
    with pytest.raises(ImageNetWeightsError) as e:
        im.resolve_imagenet_weights("auto")
    msg = str(e.value)
    assert "\n" not in msg
    for needle in (
        im.IMAGENET_URL,
        str(im.imagenet_cache_path()),
        "imagenet_weights=PATH",
        "imagenet_weights=none",
    ):
        assert needle in msg, needle


def test_local_path_and_none(tmp_path, caplog):
    p = tmp_path / "r18.pth"
    torch.save(fake_imagenet_state(), p)
    assert im.resolve_imagenet_weights(str(p)) == p
    with pytest.raises(ImageNetWeightsError, match="missing.pth: ImageNet weights file not found"):
        im.resolve_imagenet_weights(str(tmp_path / "missing.pth"))
    with caplog.at_level(logging.WARNING, logger="selfodom_model.training.imagenet"):
        assert im.resolve_imagenet_weights("none") is None and im.resolve_imagenet_weights(None) is None
    assert "random weights" in caplog.text


@pytest.mark.slow
def test_trainer_with_auto_loads_the_weights_into_both_encoders(tmp_path, monkeypatch):
    url, sd = _cached_fake(tmp_path)
    monkeypatch.setattr(im, "IMAGENET_URL", url)
    shards = tmp_path / "shards"
    make_shards(shards, {"a": "train"}, n_frames=4, height=40, width=48)  # >= the 33-px minimum
    cfg = Config(
        shards=str(shards),
        out=str(tmp_path / "run"),
        stage="depth-pretrain",
        window=3,
        epochs_depth_pretrain=0,
        epoch_size=2,
        batch_size=1,
        workers=0,
        pose_hidden=16,
        progress=False,
        export=False,
        tensorboard=False,
        imagenet_weights="auto",
    )
    res = train(cfg)
    pose_conv1 = res.posenet.visual_encoder.encoder.conv1.weight.detach().cpu()
    depth_conv1 = res.depthnet.encoder.encoder.conv1.weight.detach().cpu()
    torch.testing.assert_close(pose_conv1, adapt_conv1(sd["conv1.weight"], 6))
    torch.testing.assert_close(depth_conv1, sd["conv1.weight"])
    torch.testing.assert_close(
        res.depthnet.encoder.encoder.layer4[1].bn2.running_var.cpu(), sd["layer4.1.bn2.running_var"]
    )
