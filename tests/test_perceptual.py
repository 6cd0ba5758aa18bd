"""LPIPS through the optional ``lpips`` package: a clear error when it cannot run, the package's value when it can."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from physgaia_env.tasks import perceptual, score_images
from physgaia_env.tasks.perceptual import BACKBONE_WEIGHTS, LpipsUnavailable, backbone_weights_path, lpips

SHEET = Path(__file__).resolve().parents[1] / "docs" / "images" / "Cow.png"


def frames() -> tuple[np.ndarray, np.ndarray]:
    """Two real rendered frames (one camera, consecutive instants), 270 x 240 RGB."""
    sheet = iio.imread(SHEET)
    return sheet[:270, 240:480], sheet[:270, :240]


def lpips_importable() -> bool:
    if importlib.util.find_spec("lpips") is None:
        return False
    try:
        importlib.import_module("lpips")  # imports torchvision, which fails when its build does not match torch
    except (ImportError, RuntimeError, OSError):
        return False
    return True


@pytest.fixture
def empty_torch_home(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    perceptual._model.cache_clear()
    yield tmp_path / "torch"
    perceptual._model.cache_clear()


def test_missing_backbone_weights_are_a_clear_error_naming_file_folder_and_source(empty_torch_home):
    pred, gt = frames()
    folder = empty_torch_home / "hub" / "checkpoints"
    assert backbone_weights_path("alex") == folder / "alexnet-owt-7be5be79.pth"
    with pytest.raises(LpipsUnavailable) as error:
        lpips(pred, gt)
    message = str(error.value)
    assert f"alexnet-owt-7be5be79.pth are not in {folder}" in message
    assert BACKBONE_WEIGHTS["alex"] in message and "TORCH_HOME" in message
    assert not folder.exists() or not any(folder.iterdir())  # nothing was downloaded
    with pytest.raises(LpipsUnavailable, match=r"vgg16-397923af\.pth are not in"):
        score_images({"c": pred[None]}, {"c": gt[None]}, lpips_net="vgg")


def test_missing_package_is_a_clear_error_naming_the_extra(empty_torch_home, monkeypatch):
    monkeypatch.setitem(sys.modules, "lpips", None)  # as if the extra were not installed
    weights = backbone_weights_path("alex")
    weights.parent.mkdir(parents=True)
    weights.write_bytes(b"present")  # only the package is missing: the message must say so alone
    pred, gt = frames()
    with pytest.raises(LpipsUnavailable) as error:
        lpips(pred, gt)
    message = str(error.value)
    assert "physgaia-env[lpips]" in message and "torchvision build matching torch" in message
    assert "weights" not in message


def test_bad_arguments_raise_before_loading_anything():
    pred, gt = frames()
    with pytest.raises(ValueError, match=r"unknown LPIPS network 'resnet'; choose one of \['alex', 'squeeze', 'vgg'\]"):
        lpips(pred, gt, net="resnet")


def _real_weights_available() -> bool:
    return lpips_importable() and backbone_weights_path("alex").is_file()


@pytest.mark.skipif(
    not _real_weights_available(),
    reason="LPIPS needs the lpips package, a torchvision matching torch and torchvision's ImageNet AlexNet weights "
    "(alexnet-owt-7be5be79.pth) in the torch hub cache, which cannot be downloaded here",
)
def test_lpips_equals_the_package_on_rendered_frames():
    import lpips as lpips_package

    pred, gt = frames()
    model = lpips_package.LPIPS(net="alex", verbose=False).eval()
    expected = float(model(lpips_package.im2tensor(pred), lpips_package.im2tensor(gt)).item())
    assert lpips(pred, gt) == pytest.approx(expected, abs=1e-6)
    assert lpips(pred / 255.0, gt / 255.0) == pytest.approx(expected, abs=1e-6)
    assert lpips(gt, gt) == pytest.approx(0.0, abs=1e-7)
    assert 0.0 < expected < 1.0
    score = score_images({"c": np.stack([pred, gt])}, {"c": np.stack([gt, gt])}, lpips_net="alex")
    assert score.lpips == pytest.approx(expected / 2, abs=1e-6) and score.to_dict()["lpips_net"] == "alex"
    with pytest.raises(ValueError, match=r"LPIPS needs RGB images of shape \(H, W, 3\)"):
        lpips(pred[..., 0], gt[..., 0])
