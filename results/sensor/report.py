"""Gather the experiment's numbers from its work folder into results.json (run.sh's last stage).

python results/sensor/report.py WORK --out results/sensor/results.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pipelines.revision import git_revision
from pipelines.stats import fisher_p

SETS = ("clean", "compensated", "uncompensated")


def _eval(path: Path) -> dict[str, Any]:
    res = json.loads((path / "results.json").read_text())
    keys = ("n_success", "n_trials", "n_failure_force", "n_timeout", "checkpoint_step")
    return {k: res[k] for k in keys} | {"seeds": f"{res['seeds'][0]}-{res['seeds'][-1]}"}


def _evals(work: Path) -> dict[str, dict[str, Any]]:
    """Every evaluated run, NAME (training seed 0) or NAME_sSEED, with the Fisher p against the
    clean run of the same training seed."""
    out = {p.name: _eval(p) for p in sorted((work / "eval").iterdir()) if (p / "results.json").is_file()}
    for name, res in out.items():
        seed = name.partition("_s")[2]
        clean = out.get("clean" + (f"_s{seed}" if seed else ""))
        if clean is not None and not name.startswith("clean"):
            res["fisher_p_vs_clean"] = fisher_p(
                res["n_success"], res["n_trials"], clean["n_success"], clean["n_trials"]
            )
    return out


def _pooled(evals: dict[str, dict[str, Any]], name: str) -> dict[str, Any] | None:
    """`name` against clean summed over the training seeds both were run with."""
    pairs = [(r, evals.get("clean" + k[len(name) :])) for k, r in evals.items() if k.split("_s")[0] == name]
    pairs = [(r, c) for r, c in pairs if c is not None]
    if not pairs:
        return None
    s, n = sum(r["n_success"] for r, _ in pairs), sum(r["n_trials"] for r, _ in pairs)
    cs, cn = sum(c["n_success"] for _, c in pairs), sum(c["n_trials"] for _, c in pairs)
    return {"training_seeds": len(pairs), name: f"{s}/{n}", "clean": f"{cs}/{cn}", "fisher_p": fisher_p(s, n, cs, cn)}


def _json(path: Path) -> Any:
    return json.loads(path.read_text()) if path.is_file() and path.read_text().strip() else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    work = Path(args.work)
    wrench = _json(work / "wrench_vs_clean.json") | (_json(work / "wrench_truthcal_vs_clean.json") or {})
    evals = _evals(work)
    out = {
        "revision": git_revision(),
        "calibration": (work / "logs" / "calibrate.log").read_text().strip().splitlines()[-1],
        "wrench_tcp_vs_clean": {Path(k).stem: v for k, v in wrench.items()},
        "check": {name: _json(work / f"check_{name}.json") for name in SETS},
        "evaluation_validation_seeds": evals,
        "pooled_over_training_seeds": {n: _pooled(evals, n) for n in SETS[1:] if _pooled(evals, n)},
    }
    text = json.dumps(out, indent=1).replace(str(work.resolve()), "WORK").replace(str(work), "WORK")
    Path(args.out).write_text(text + "\n")  # the work folder's own path is this machine's, not the result's
    print(json.dumps({k: out[k] for k in ("evaluation_validation_seeds", "pooled_over_training_seeds")}, indent=1))


if __name__ == "__main__":
    main()
