"""LPIPS, the learned perceptual image distance, through the ``lpips`` package (optional extra).

PhysGaia reports LPIPS next to PSNR and SSIM; this module wraps the ``lpips`` package that its
evaluation uses (``lpips.LPIPS(net=...)``, version 0.1, inputs scaled to [-1, 1]) rather than a
re-implementation. Install it with ``pip install 'physgaia-env[lpips]'``.

Two things the package needs are not in it:

* torchvision, in the build that matches the installed torch (for a CPU torch, the CPU build from
  the PyTorch wheel index; the default torchvision wheel on PyPI is linked against the CUDA build
  of torch and fails to import next to a CPU one);
* the backbone's ImageNet weights (torchvision's AlexNet, VGG16 or SqueezeNet 1.1), which
  torchvision downloads into the torch hub cache on first use. ``lpips`` ships only its small
  calibration layers.

:func:`lpips` loads the backbone from the torch hub cache only and never downloads: when the file
is missing (or the package cannot be imported) it raises :class:`LpipsUnavailable` naming the file,
where to get it and the folder to put it in.
"""

from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path

import numpy as np

from .metrics import _image_pair

BACKBONE_WEIGHTS = {
    "alex": "https://download.pytorch.org/models/alexnet-owt-7be5be79.pth",
    "vgg": "https://download.pytorch.org/models/vgg16-397923af.pth",
    "squeeze": "https://download.pytorch.org/models/squeezenet1_1-b8a52dc0.pth",
}
"""The file torchvision loads for each LPIPS backbone (``<Model>_Weights.IMAGENET1K_V1``)."""


class LpipsUnavailable(RuntimeError):
    """LPIPS cannot run here: the ``lpips`` package, torchvision or the backbone weights are missing."""


def backbone_weights_path(net: str = "alex") -> Path:
    """Where torchvision looks for the ImageNet weights of ``net``: ``<torch hub dir>/checkpoints``.

    The hub folder is ``$TORCH_HOME/hub`` (by default ``~/.cache/torch/hub``).
    """
    import torch

    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(BACKBONE_WEIGHTS[_checked_net(net)])


def _checked_net(net: str) -> str:
    if net not in BACKBONE_WEIGHTS:
        raise ValueError(f"unknown LPIPS network {net!r}; choose one of {sorted(BACKBONE_WEIGHTS)}")
    return net


@functools.lru_cache(maxsize=None)
def _model(net: str):
    """The ``lpips.LPIPS`` model of ``net`` in eval mode, built from local files only (cached)."""
    problems = []
    weights = backbone_weights_path(net)
    if not weights.is_file():
        problems.append(
            f"the {net} backbone weights {weights.name} are not in {weights.parent}; they cannot be downloaded "
            f"at run time here: fetch {BACKBONE_WEIGHTS[net]} on a machine with internet access and copy it "
            "into that folder (set TORCH_HOME to use another cache folder)"
        )
    try:
        import lpips as lpips_package
    except (ImportError, RuntimeError, OSError) as error:  # torchvision raises the latter two when its build does not match torch
        import torch

        problems.append(
            f"the lpips package or torchvision does not import ({type(error).__name__}: {error}); install "
            f"'physgaia-env[lpips]' and the torchvision build matching torch {torch.__version__} (for a CPU "
            "torch, the CPU build from the PyTorch wheel index)"
        )
    if problems:
        raise LpipsUnavailable("LPIPS is unavailable: " + "; and ".join(problems))
    with warnings.catch_warnings():  # lpips passes torchvision's deprecated ``pretrained=`` argument
        warnings.filterwarnings("ignore", message=r".*('pretrained'|weight enum)", category=UserWarning)
        return lpips_package.LPIPS(net=net, verbose=False).eval()


def lpips(pred, gt, *, net: str = "alex") -> float:
    """LPIPS distance of one RGB image pair, (H, W, 3): 0 for identical images, larger is more different.

    Images are uint8 (range 255) or floats in [0, 1], as for :func:`~physgaia_env.tasks.metrics.psnr`,
    and are scaled to [-1, 1] as ``lpips`` expects. ``net`` is the backbone: ``"alex"`` (the
    ``lpips`` default), ``"vgg"`` or ``"squeeze"``. Raises :class:`LpipsUnavailable` when the
    package or the backbone weights are missing (see the module docstring).
    """
    model = _model(_checked_net(net))
    import torch

    p, g, data_range = _image_pair(pred, gt)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"LPIPS needs RGB images of shape (H, W, 3), got {p.shape}")

    def tensor(image: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(image / data_range * 2.0 - 1.0).permute(2, 0, 1)[None].float()

    with torch.no_grad():
        try:
            distance = model(tensor(p), tensor(g))
        except RuntimeError as error:
            raise ValueError(f"LPIPS ({net}) cannot score images of shape {p.shape}: {error}") from None
    return float(distance.item())
