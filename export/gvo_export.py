"""Export trained GVO-lite weights to the two ONNX graphs shipped in nglo_rt/models/.

    python -m export.gvo_export --weights export/runs/gvo/gvo.pt

The graph is split where that avoids recomputation: ``gvo_encoder.onnx`` (patch -> head input,
once per point) and ``gvo_head.onnx`` (head input, candidates -> angles). Constants are folded by
the exporter. Also writes ``gvo_card.json`` (the model card: shape, runtime settings, and the
training record) next to them.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import torch

from .gvo_model import GvoEncoder, GvoHead, GvoNet, GvoShape

MODELS_DIR = Path(__file__).resolve().parents[1] / "python" / "nglo_rt" / "models"
OPSET = 17


def load_net(weights: Path) -> GvoNet:
    state = torch.load(weights, weights_only=False)
    net = GvoNet(GvoShape(**state["shape"]))
    net.load_state_dict(state["model"])
    return net.eval()


def export(net: GvoNet, out_dir: Path) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    m, h, f = net.shape.m, net.shape.head, net.shape.inputs
    enc_path, head_path = out_dir / "gvo_encoder.onnx", out_dir / "gvo_head.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            GvoEncoder(net), (torch.zeros(2, m, f),), str(enc_path),
            input_names=["features"], output_names=["code", "scores"],
            dynamic_axes={"features": {0: "P"}, "code": {0: "P"}, "scores": {0: "P"}},
            opset_version=OPSET, do_constant_folding=True, dynamo=False)
        torch.onnx.export(
            GvoHead(net), (torch.zeros(2, h), torch.zeros(2, 4, 3)), str(head_path),
            input_names=["code", "candidates"], output_names=["angles"],
            dynamic_axes={"code": {0: "P"}, "candidates": {0: "P", 1: "K"}, "angles": {0: "P", 1: "K"}},
            opset_version=OPSET, do_constant_folding=True, dynamo=False)
    return enc_path, head_path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="export/runs/gvo/gvo.pt")
    ap.add_argument("--out", default=str(MODELS_DIR))
    ap.add_argument("--candidates", type=int, default=None, help="runtime candidates per point")
    ap.add_argument("--spread-deg", type=float, default=None, help="runtime cap half-angle")
    args = ap.parse_args(argv)
    from nglo_rt import _core

    weights = Path(args.weights)
    net = load_net(weights)
    enc, head = export(net, Path(args.out))
    record_path = weights.parent / "record.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else None
    card = {
        "model": "GVO-lite (nglo_rt), see README 'GVO design'",
        "shape": {**net.shape.to_dict(), "m": net.shape.m},
        "runtime": {"candidates": args.candidates or _core.GVO_DEFAULTS["candidates"],
                    "spread_deg": args.spread_deg or _core.GVO_DEFAULTS["spread_deg"],
                    "score_power": _core.GVO_DEFAULTS["score_power"],
                    "selection": ["solve", "argmin", "plane"][_core.GVO_DEFAULTS["selection"]]},
        "files": {"encoder": enc.name, "head": head.name},
        "parameters": sum(p.numel() for p in net.parameters()),
        "onnx_opset": OPSET,
        "exported_from": str(weights),
        "training": record,
    }
    (Path(args.out) / "gvo_card.json").write_text(json.dumps(card, indent=1) + "\n")
    print(f"wrote {enc} ({enc.stat().st_size} B), {head} ({head.stat().st_size} B), card")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
