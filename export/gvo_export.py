"""Export trained GVO weights to the ONNX graph shipped in nglo_rt/models/.

    python -m export.gvo_export --weights export/runs/gvo/gvo.pt

``gvo.onnx``: features (P, C, F) -> predicted angles (P, C), blend weights (P, C) for C
candidates; the feature standardisation is folded into it. Also writes ``gvo_card.json`` (the
model card: shape, runtime settings and the training record) next to it.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import torch

from .gvo_model import GvoNet, GvoShape

MODELS_DIR = Path(__file__).resolve().parents[1] / "python" / "nglo_rt" / "models"
OPSET = 17


def load_net(weights: Path) -> GvoNet:
    state = torch.load(weights, weights_only=False)
    shape = GvoShape(**{**state["shape"], "scales": tuple(state["shape"]["scales"]), "jets": tuple(state["shape"].get("jets", ()))})
    net = GvoNet(shape)
    net.load_state_dict(state["model"])
    return net.eval()


def export(net: GvoNet, out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "gvo.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            net, (torch.zeros(2, net.shape.candidates, net.shape.features),), str(path),
            input_names=["features"], output_names=["angles", "weights"],
            dynamic_axes={"features": {0: "P"}, "angles": {0: "P"}, "weights": {0: "P"}},
            opset_version=OPSET, do_constant_folding=True, dynamo=False)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="export/runs/gvo/gvo.pt")
    ap.add_argument("--out", default=str(MODELS_DIR))
    args = ap.parse_args(argv)
    from nglo_rt import _core

    weights = Path(args.weights)
    net = load_net(weights)
    if (list(net.shape.scales) != list(_core.GVO_DEFAULTS["scales"])
            or list(net.shape.jets) != list(_core.GVO_DEFAULTS["jet_scales"])
            or net.shape.candidates != _core.GVO_DEFAULTS["candidates"]
            or net.shape.features != _core.GVO_DEFAULTS["features"]):
        raise SystemExit("the model's candidates or features differ from the core's")
    path = export(net, Path(args.out))
    record_path = weights.parent / "record.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else None
    card = {
        "model": "GVO scale head (nglo_rt), see README 'GVO'",
        "shape": net.shape.to_dict(),
        "files": {"model": path.name},
        "parameters": sum(p.numel() for p in net.parameters()),
        "onnx_opset": OPSET,
        "exported_from": str(weights),
        "training": record,
    }
    (Path(args.out) / "gvo_card.json").write_text(json.dumps(card, indent=1) + "\n")
    print(f"wrote {path} ({path.stat().st_size} B) and the card")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
