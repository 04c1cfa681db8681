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


def _evals(work: Path, folder: str = "eval") -> dict[str, dict[str, Any]]:
    """Every evaluated run in WORK/folder, NAME (training seed 0) or NAME_sSEED, with the Fisher p
    against the clean run of the same training seed and folder."""
    if not (work / folder).is_dir():
        return {}
    out = {p.name: _eval(p) for p in sorted((work / folder).iterdir()) if (p / "results.json").is_file()}
    for name, res in out.items():
        seed = name.partition("_s")[2]
        clean = out.get("clean" + (f"_s{seed}" if seed else ""))
        if clean is not None and not name.startswith("clean"):
            res["fisher_p_vs_clean"] = fisher_p(
                res["n_success"], res["n_trials"], clean["n_success"], clean["n_trials"]
            )
    return out


def _pooled(
    evals: dict[str, dict[str, Any]],
    name: str,
    refs: dict[str, dict[str, Any]] | None = None,
    ref: str = "clean",
    labels: tuple[str, str] | None = None,
) -> dict[str, Any] | None:
    """`name` against `ref` (in `refs`, default `evals`) summed over the training seeds both were
    run with; `labels` name the two counts (default: `name`, `ref`)."""
    refs = evals if refs is None else refs
    label, ref_label = labels or (name, ref)
    pairs = [(r, refs.get(ref + k[len(name) :])) for k, r in evals.items() if k.split("_s")[0] == name]
    pairs = [(r, c) for r, c in pairs if c is not None]
    if not pairs:
        return None
    s, n = sum(r["n_success"] for r, _ in pairs), sum(r["n_trials"] for r, _ in pairs)
    cs, cn = sum(c["n_success"] for _, c in pairs), sum(c["n_trials"] for _, c in pairs)
    return {
        "training_seeds": len(pairs),
        label: f"{s}/{n}",
        ref_label: f"{cs}/{cn}",
        "fisher_p": fisher_p(s, n, cs, cn),
    }


def _deployed_vs_clean_sensor(deployed: dict[str, dict[str, Any]], evals: dict[str, dict[str, Any]]) -> dict:
    """Each run through the biased sensor against the same policy on the sim's clean sensor."""
    out: dict[str, Any] = {}
    for name, res in deployed.items():
        if name in evals:
            e = evals[name]
            out[name] = {
                "deployed": f"{res['n_success']}/{res['n_trials']}",
                "clean_sensor": f"{e['n_success']}/{e['n_trials']}",
                "fisher_p": fisher_p(res["n_success"], res["n_trials"], e["n_success"], e["n_trials"]),
            }
    return out


# each split run's references: (label, the folder's runs, the run name) -- the policy with none and with all
# of the shift, and for the reversed clean policy the compensated policy with the same shift
_SHIFT_REFS = {
    "force": (("no_shift", "deployed", "compensated"), ("full_shift", "eval", "compensated")),
    "torque": (("no_shift", "deployed", "compensated"), ("full_shift", "eval", "compensated")),
    "reverse": (
        ("no_shift", "eval", "clean"),
        ("opposite_shift", "deployed", "clean"),
        ("same_shift", "eval", "compensated"),
    ),
}


def _shift(shift: dict[str, dict[str, Any]], folders: dict[str, dict[str, dict[str, Any]]]) -> dict:
    """Each shift run (force_sSEED, torque, reverse) against its references (_SHIFT_REFS), per
    training seed and pooled."""
    out: dict[str, Any] = {}
    for name, res in shift.items():
        part = name.split("_s")[0]
        row = dict(res)
        for label, folder, ref in _SHIFT_REFS.get(part, ()):
            other = folders[folder].get(ref + name[len(part) :])
            if other is not None:
                row[f"fisher_p_vs_{label}"] = fisher_p(
                    res["n_success"], res["n_trials"], other["n_success"], other["n_trials"]
                )
        out[name] = row
    for part, refs in _SHIFT_REFS.items():
        for label, folder, ref in refs:
            pooled = _pooled(shift, part, folders[folder], ref, (part, f"{ref}_{label}"))
            if pooled is not None:
                out[f"pooled_{part}_vs_{label}"] = pooled
    return out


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
    deployed = _evals(work, "eval_deployed")
    if deployed:  # run.sh's deployed stage: through the recordings' biased sensor, corrected as trained
        pooled = {n: _pooled(deployed, n) for n in SETS[1:] if _pooled(deployed, n)}
        out["evaluation_deployed"] = deployed
        out["pooled_deployed"] = pooled
        out["deployed_vs_clean_sensor"] = _deployed_vs_clean_sensor(deployed, evals)
        out["pooled_deployed_vs_clean_sensor"] = {
            n: p for n in SETS if (p := _pooled(deployed, n, evals, n, ("deployed", "clean_sensor"))) is not None
        }
        out["pooled_deployed_vs_clean_policy_on_clean_sensor"] = {
            n: p for n in SETS[1:] if (p := _pooled(deployed, n, evals)) is not None
        }
    shift = _evals(work, "eval_shift")
    if (work / "logs" / "shift_files.log").is_file():  # the residual the shift files split, and what training saw of it
        out["residual"] = json.loads((work / "logs" / "shift_files.log").read_text().strip().splitlines()[-1])
    if shift:  # run.sh's shift stage: the compensated policy shown half of its training residual
        out["evaluation_shift"] = _shift(shift, {"deployed": deployed, "eval": evals})
    text = json.dumps(out, indent=1)
    # the work folder's own path is this machine's, not the result's (nor where its links lead)
    roots = {str(work), str(work.resolve()), *(str(p.resolve().parent) for p in work.iterdir() if p.is_symlink())}
    for root in sorted(roots, key=len, reverse=True):
        text = text.replace(root, "WORK")
    Path(args.out).write_text(text + "\n")
    shown = ("evaluation_validation_seeds", "pooled_over_training_seeds", "pooled_deployed", "deployed_vs_clean_sensor")
    print(json.dumps({k: out[k] for k in shown if k in out}, indent=1))


if __name__ == "__main__":
    main()
