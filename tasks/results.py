"""Task results: their common JSON record, versioned JSON files and the outlier plot (written atomically)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from physgaia_env.atomic import write_atomic

from .metrics import METRIC_VERSION


def result_record(task: str, protocol, scene: str, model: str, episode: dict, metrics: dict, **extra) -> dict:
    """The JSON record every task result shares; `extra` fields (e.g. ``split``) follow ``scene``."""
    return {"task": task, "metric_version": METRIC_VERSION, "protocol": protocol.as_dict(), "scene": scene, **extra,
            "model": model, "episode": episode, "metrics": metrics}


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, data)


def save_text(text: str, path: str | Path) -> Path:
    path = Path(path)
    _write_atomic(path, text.encode())
    return path


def save_json(result: dict, path: str | Path) -> Path:
    """Write a result dict (``ForecastResult.to_dict()``, ...) as indented JSON."""
    path = Path(path)
    _write_atomic(path, (json.dumps(result, indent=2, sort_keys=False) + "\n").encode())
    return path


def outlier_plot_png(result: dict) -> bytes:
    """PNG of the outlier percentage per scored frame, one line per threshold (a forecasting result dict)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    metrics = result["metrics"]
    start = result["protocol"]["scored_frames"][0]
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    ax = fig.add_subplot()
    for threshold in metrics["thresholds"]:
        curve = np.asarray(threshold["outlier_curve"])
        label = f"delta = {threshold['relative']:g} x extent ({100 * threshold['delta_m']:.2g} cm): AUOP {threshold['auop']:.1f}"
        ax.plot(start + np.arange(len(curve)), curve, label=label)
    ax.set_xlabel("episode frame (scored frames only)")
    ax.set_ylabel("outliers (% of predicted points)")
    ax.set_ylim(-2, 102)
    ax.set_title(f"{result['scene']} / {result['protocol']['id']} / {result['model']}: "
                 f"TD {100 * metrics['td_m']:.2f} cm, AUOP {metrics['auop_mean']:.1f}", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def save_outlier_plot(result: dict, path: str | Path) -> Path:
    path = Path(path)
    _write_atomic(path, outlier_plot_png(result))
    return path
