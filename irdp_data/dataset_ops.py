"""Dataset operations: filter, merge, remove, recompute (docs/dataset.md, "Operations").

Every operation builds a complete new dataset with the store's public API (`DatasetWriter`,
`copy_episode`) in a folder beside the target, `.<name>.edit-<token>`, and only then makes it
visible:
- a new output (filter, merge): one `rename` of the finished folder onto the free name;
- an in-place edit (remove, recompute), under the dataset's writer lock:
    1. build the new dataset in `.<name>.edit-<token>` (a crash here leaves the old dataset and a
       stale folder, removed by the next operation);
    2. write the marker `.<name>.edit.json` (atomic) naming the token: the new dataset is complete;
    3. exchange the two folders in one `renameat2(RENAME_EXCHANGE)` (Linux; elsewhere two renames,
       which the marker makes recoverable);
    4. delete the old dataset (now in the edit folder), then the marker.
  A crash leaves either the old or the new dataset at the path, never a mix. `recover_edit`, run
  by every operation before it starts, finishes an edit whose marker exists (a new dataset that
  was complete is put in place, never thrown away) and removes stale folders.
Each new dataset's root attributes keep the source's and append an entry to `history`.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import shutil
import sys
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import DatasetError
from irdp_data.ingest_config import stored_scaled_decode
from irdp_data.leftovers import remove_stale
from irdp_data.selection import Selection, select_episodes

__all__ = [
    "OpResult",
    "filter_dataset",
    "merge_datasets",
    "remove_episodes",
    "recompute_stiffness",
    "recompute_wrench",
    "recover_edit",
]

Hook = Callable[[str], None]  # called at named steps ("copied 3", "built", "swapped"); tests crash there
_ROOT_MANAGED = ("irdp_format_version", "n_episodes", "episodes")  # the store writes these itself


@dataclass
class OpResult:
    """What an operation changed, as lines for the user."""

    path: Path
    lines: list[str] = field(default_factory=list)
    n_episodes: int = 0


# --------------------------------------------------------------------------------------------
# Building and swapping


def _edit_dir(path: Path, token: str) -> Path:
    return path.parent / f".{path.name}.edit-{token}"


def _new_token() -> str:
    """An edit's token, naming its process (leftovers.py), so a later run can tell a killed
    edit's build folder from a live one's."""
    return f"{os.getpid()}-{uuid.uuid4().hex[:12]}"


def _marker(path: Path) -> Path:
    return path.parent / f".{path.name}.edit.json"


def _remove_tree(folder: Path) -> None:
    """A build folder with what the store left beside it (its lock, its first-commit temp)."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.with_name(f".{folder.name}.lock").unlink(missing_ok=True)
    for tmp in folder.parent.glob(f".{folder.name}.tmp-*"):
        shutil.rmtree(tmp, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise DatasetError(f"{b}: cannot swap in the edited dataset: {os.strerror(err)}")


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_marker(path: Path, token: str, op: str) -> None:
    marker = _marker(path)
    tmp = marker.with_name(marker.name + ".partial")
    tmp.write_text(json.dumps({"token": token, "op": op}))
    os.replace(tmp, marker)
    _fsync_dir(path.parent)


def _has_token(path: Path, token: str) -> bool:
    try:
        attrs = json.loads((path / "zarr.json").read_text()).get("attributes", {})
    except (OSError, ValueError):
        return False
    return any(h.get("token") == token for h in attrs.get("history", []))


def _finish_swap(path: Path, token: str, hook: Hook) -> None:
    """Steps 3-4: the complete new dataset in `.edit-<token>` goes to `path`; the old one goes."""
    new = _edit_dir(path, token)
    old = new.with_name(new.name + ".old")
    if path.exists() and not _has_token(path, token):
        if not _exchange(new, path):
            os.rename(path, old)  # no atomic exchange here: the marker covers the moment between
            hook("half-swapped")
            os.rename(new, path)
        _fsync_dir(path.parent)
    elif not path.exists():  # a fallback swap interrupted between its two renames
        os.rename(new, path)
    hook("swapped")
    _remove_tree(new)
    _remove_tree(old)
    _marker(path).unlink(missing_ok=True)


def recover_edit(path: str | Path, say: Callable[[str], None] = print) -> None:
    """Finish an edit a crash interrupted after its new dataset was complete; remove stale
    build folders (a crash before that point leaves the old dataset as it was)."""
    path = Path(path)
    marker = _marker(path)
    if marker.exists():
        token = json.loads(marker.read_text())["token"]
        new = _edit_dir(path, token)
        if _has_token(path, token) or (new / "zarr.json").is_file():
            say(f"warning: {path}: finishing an edit interrupted by a crash ({json.loads(marker.read_text())['op']})")
            _finish_swap(path, token, lambda _: None)
        marker.unlink(missing_ok=True)
    # build folders of killed edits, and what the store left beside them (their temporary
    # folders `..<name>.edit-<token>.tmp-*`, their lock files)
    remove_stale(path.parent, f".{path.name}.edit")
    remove_stale(path.parent, f"..{path.name}.edit")


def _build(
    out: Path,
    sources: Sequence[tuple[Any, int, dict[str, Any]]],
    root_attrs: dict[str, Any],
    hook: Hook,
    transform: Callable[[Any, dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None,
    progress: bool = False,
) -> int:
    """A new dataset at `out` from (source Dataset, episode index, provenance) triples, in order."""
    from tqdm import tqdm

    from irdp_data.store import DatasetWriter, copy_episode

    if not sources:
        raise DatasetError(f"{out}: no episodes to write")
    with DatasetWriter(out, root_attrs=root_attrs) as writer:
        for n, (src, index, prov) in enumerate(tqdm(sources, desc=out.name[:30], disable=not progress, leave=False)):
            fn = (lambda slab, src=src: transform(src, slab)) if transform is not None else None
            copy_episode(src, index, writer, provenance=prov, transform=fn)
            hook(f"copied {n}")
    hook("built")
    return len(sources)


def _history(attrs: dict[str, Any], op: str, token: str, **detail: Any) -> list[dict[str, Any]]:
    entry = {"op": op, "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "token": token, **detail}
    return [*attrs.get("history", []), entry]


def _root(attrs: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in attrs.items() if k not in _ROOT_MANAGED}


def _episodes(ds: Any) -> list[dict[str, Any]]:
    return [dict(ds.episode_info(i)) for i in range(ds.n_episodes)]


def _progress() -> bool:
    return sys.stderr.isatty()


@dataclass
class _InPlace:
    """The lock, recovery and swap around an in-place edit of `path`."""

    path: Path
    op: str
    hook: Hook
    token: str = field(default_factory=_new_token)

    def run(self, body: Callable[[Any, Path, str], OpResult]) -> OpResult:
        from irdp_data.store import DatasetWriter, open_dataset

        if not (self.path / "zarr.json").is_file():
            raise DatasetError(f"{self.path}: not an irdp dataset (no zarr.json)")
        with DatasetWriter(self.path):  # the writer lock (an ingest waits); a crashed ingest is recovered
            recover_edit(self.path)
            new = _edit_dir(self.path, self.token)
            try:
                result = body(open_dataset(self.path), new, self.token)
            except BaseException:
                _remove_tree(new)
                raise
            _write_marker(self.path, self.token, self.op)
            self.hook("marked")
            _finish_swap(self.path, self.token, self.hook)
        return result


def _new_output(out: Path, build: Callable[[Path, str], OpResult], hook: Hook) -> OpResult:
    """Build into `.<out>.edit-<token>`, then rename onto `out` (which must not hold anything)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out}: exists; choose a new --out (the operations never overwrite a dataset)")
    recover_edit(out)
    token = _new_token()
    tmp = _edit_dir(out, token)
    try:
        result = build(tmp, token)
        try:
            if out.exists():
                out.rmdir()  # an empty folder the user made
            os.rename(tmp, out)
        except OSError as err:  # another command wrote `out` meanwhile
            raise DatasetError(f"{out}: cannot put the new dataset in place: {err.strerror}") from None
        _fsync_dir(out.parent)
    finally:
        _remove_tree(tmp)
    hook("renamed")
    return result


def _no_hook(_: str) -> None:
    pass


def _describe(i: int, prov: dict[str, Any]) -> str:
    task = prov.get("task") or "?"
    ok = {True: "success", False: "failed", None: "success ?"}[prov.get("success")]
    return f"episode {i}: {prov.get('n_steps', '?')} steps, task {task}, {ok}, {prov.get('source')}"


# --------------------------------------------------------------------------------------------
# The operations


def filter_dataset(src_path: str | Path, out: str | Path, selection: Selection, hook: Hook = _no_hook) -> OpResult:
    """Copy the selected episodes of `src_path` into a new dataset `out` (the source is untouched)."""
    from irdp_data.store import open_dataset

    src_path, out = Path(src_path), Path(out)
    _refuse_same(src_path, out)
    src = open_dataset(src_path)
    episodes = _episodes(src)
    chosen = select_episodes(episodes, selection)
    if not chosen:
        raise DatasetError(f"{src_path}: no episode matches the selection ({selection.describe()})")

    def build(tmp: Path, token: str) -> OpResult:
        root = {**_root(src.attrs)}
        root["history"] = _history(
            src.attrs, "filter", token, source=str(src_path.resolve()), episodes=chosen, selection=selection.describe()
        )
        _build(tmp, [(src, i, episodes[i]) for i in chosen], root, hook, progress=_progress())
        lines = [f"{out}: {len(chosen)} of {src.n_episodes} episodes of {src_path} ({selection.describe()})"]
        lines += [f"  new {n} <- {_describe(i, episodes[i])}" for n, i in enumerate(chosen)]
        return OpResult(out, lines, len(chosen))

    return _new_output(out, build, hook)


def merge_datasets(inputs: Sequence[str | Path], out: str | Path, hook: Hook = _no_hook) -> OpResult:
    """Episodes of every input, in order, into a new dataset `out`. The inputs must agree on the
    grid rate, the stiffness parameters and the arrays; frames of another size are resized to the
    first input's; an episode already taken from an earlier input (same source and segment) is
    skipped."""
    from irdp_data.images import resize_rgb
    from irdp_data.store import open_dataset

    out = Path(out)
    if len(inputs) < 2:
        raise DatasetError("merge: expected at least two datasets")
    for p in inputs:
        _refuse_same(Path(p), out)
    datasets = [open_dataset(p) for p in inputs]
    first = datasets[0]
    lines: list[str] = []
    for ds in datasets[1:]:
        _check_mergeable(first, ds)
    image_keys = [k for k, a in first.arrays.items() if a.ndim == 4]
    seen: dict[tuple[Any, str], str] = {}
    sources: list[tuple[Any, int, dict[str, Any]]] = []
    for ds in datasets:
        taken = skipped = 0
        for i, prov in enumerate(_episodes(ds)):
            key = _identity(prov)
            if key in seen:
                skipped += 1
                lines.append(f"  skipped {ds.path} episode {i}: the same source is already episode {seen[key]}")
                continue
            seen[key] = f"{len(sources)} (from {ds.path})"
            sources.append((ds, i, prov))
            taken += 1
        resized = [k for k in image_keys if ds.arrays[k].shape[1:] != first.arrays[k].shape[1:]]
        note = ""
        if resized:
            h, w = first.arrays[image_keys[0]].shape[1:3]
            sh, sw = ds.arrays[resized[0]].shape[1:3]
            note = f"; frames resized from {sw}x{sh} to {w}x{h}"
        lines.append(f"  {ds.path}: {taken} episodes{f', {skipped} duplicates skipped' if skipped else ''}{note}")
    target_shapes = {k: first.arrays[k].shape[1:] for k in image_keys}

    def fit(src: Any, slab: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        for k in image_keys:
            if slab[k].shape[1:] != target_shapes[k]:
                h, w = target_shapes[k][:2]
                slab[k] = np.stack([resize_rgb(f, (w, h)) for f in slab[k]])
        return slab

    def build(tmp: Path, token: str) -> OpResult:
        root = _root(first.attrs)
        root["history"] = _history(first.attrs, "merge", token, inputs=[str(Path(p).resolve()) for p in inputs])
        _build(tmp, sources, root, hook, transform=fit, progress=_progress())
        head = f"{out}: merged {len(sources)} episodes from {len(datasets)} datasets"
        return OpResult(out, [head, *lines], len(sources))

    return _new_output(out, build, hook)


def remove_episodes(path: str | Path, spec: str, hook: Hook = _no_hook) -> OpResult:
    """Remove the episodes `spec` ("3,7-9") from the dataset at `path`, in place, atomically."""
    from irdp_data.selection import parse_episode_spec

    path = Path(path)

    def body(ds: Any, new: Path, token: str) -> OpResult:
        episodes = _episodes(ds)
        gone = parse_episode_spec(spec, ds.n_episodes)
        keep = [i for i in range(ds.n_episodes) if i not in set(gone)]
        if not keep:
            raise DatasetError(
                f"{path}: removing episodes {spec} would leave none; delete the folder itself if that is meant"
            )
        root = _root(ds.attrs)
        removed = [
            {
                "index": i,
                "source": episodes[i].get("source"),
                "sha256": episodes[i].get("sha256"),
                "segment": episodes[i].get("segment"),
            }
            for i in gone
        ]
        root["history"] = _history(ds.attrs, "remove", token, removed=removed)
        _build(new, [(ds, i, episodes[i]) for i in keep], root, hook, progress=_progress())
        lines = [f"{path}: removed {len(gone)} of {ds.n_episodes} episodes, {len(keep)} left"]
        lines += [f"  removed {_describe(i, episodes[i])}" for i in gone]
        moved = [(i, n) for n, i in enumerate(keep) if i != n]
        if moved:
            lines.append("  renumbered: " + ", ".join(f"{i}->{n}" for i, n in moved))
        return OpResult(path, lines, len(keep))

    return _InPlace(path, "remove", hook).run(body)


def recompute_stiffness(path: str | Path, changes: dict[str, float], hook: Hook = _no_hook) -> OpResult:
    """Recompute `stiffness` and `virtual_target` of every episode from the stored `wrench_world`
    and `tcp_pos` with new adaptive-stiffness parameters (`changes`: StiffnessParams fields)."""
    from dataclasses import asdict

    from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target

    path = Path(path)

    def body(ds: Any, new: Path, token: str) -> OpResult:
        missing = [k for k in ("wrench_world", "tcp_pos", "stiffness", "virtual_target") if k not in ds.arrays]
        if missing:
            raise DatasetError(f"{path}: cannot recompute stiffness without {missing}")
        old = StiffnessParams(**(ds.attrs.get("stiffness_params") or {}))
        params = StiffnessParams(**{**asdict(old), **changes})
        new_params = asdict(params)
        if params == old:
            raise DatasetError(f"{path}: the stiffness parameters are already {new_params}; nothing to recompute")

        def recompute(src: Any, slab: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            f = slab["wrench_world"][:, :3].astype(np.float64)
            k = adaptive_stiffness(f, params)
            slab["stiffness"] = k
            slab["virtual_target"] = virtual_target(slab["tcp_pos"], f, k)
            return slab

        root = _root(ds.attrs)
        root["stiffness_params"] = new_params
        if isinstance(root.get("ingest_config"), dict):
            root["ingest_config"] = {**root["ingest_config"], "stiffness": new_params}
        root["history"] = _history(
            ds.attrs, "recompute", token, stiffness_before=asdict(old), stiffness_after=new_params
        )
        sources = []
        for i, prov in enumerate(_episodes(ds)):
            if isinstance(prov.get("ingest_config"), dict):
                prov["ingest_config"] = {**prov["ingest_config"], "stiffness": new_params}
            prov["stiffness_recomputed_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            sources.append((ds, i, prov))
        k_before = np.asarray(ds.arrays["stiffness"][: ds.n_steps])
        _build(new, sources, root, hook, transform=recompute, progress=_progress())
        changed = ", ".join(f"{k} {asdict(old)[k]:g} -> {v:g}" for k, v in new_params.items() if asdict(old)[k] != v)
        from irdp_data.store import open_dataset

        k_after = np.asarray(open_dataset(new).arrays["stiffness"][: ds.n_steps])
        lines = [
            f"{path}: stiffness and virtual_target recomputed for {ds.n_episodes} episodes ({ds.n_steps} steps): {changed}",
            f"  stiffness [N/m] was {k_before.min():.0f}..{k_before.max():.0f} (mean {k_before.mean():.0f}), "
            f"now {k_after.min():.0f}..{k_after.max():.0f} (mean {k_after.mean():.0f})",
        ]
        return OpResult(path, lines, ds.n_episodes)

    return _InPlace(path, "recompute", hook).run(body)


def recompute_wrench(path: str | Path, calibration: Any, hook: Hook = _no_hook) -> OpResult:
    """Apply a wrist sensor's calibration (irdp_data/ft_calibration.py) to every episode from the
    stored `wrench_tcp`: the reading behind it (the episode's own correction undone), corrected
    anew, then `wrench_world`, `stiffness` and `virtual_target` follow. Every episode must share
    one sensor mount and one previous correction (each is in its provenance `wrench`)."""
    from dataclasses import asdict

    from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target
    from irdp_data.frames import wrench_tcp_to_world
    from irdp_data.ft_calibration import Correction

    path = Path(path)

    def body(ds: Any, new: Path, token: str) -> OpResult:
        missing = [k for k in ("wrench_tcp", "tcp_quat", "tcp_pos") if k not in ds.arrays]
        if missing:
            raise DatasetError(f"{path}: cannot recompute the wrench without {missing}")
        episodes = _episodes(ds)
        olds = {json.dumps(p.get("wrench", {}).get("ft_calibration"), sort_keys=True) for p in episodes}
        mounts = {json.dumps(p.get("wrench", {}).get("sensor_to_tcp"), sort_keys=True) for p in episodes}
        if len(olds) > 1 or len(mounts) > 1:
            raise DatasetError(f"{path}: the episodes were corrected differently; recompute each set alone (filter)")
        old = Correction.from_dict(episodes[0].get("wrench"))
        new_corr = Correction(calibration, old.mount)
        params = StiffnessParams(**(ds.attrs.get("stiffness_params") or {}))

        def recompute(src: Any, slab: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            quat = slab["tcp_quat"].astype(np.float64)
            w_tcp = new_corr.apply(old.undo(slab["wrench_tcp"].astype(np.float64), quat), quat)
            w_world = wrench_tcp_to_world(w_tcp, quat)
            k = adaptive_stiffness(w_world[:, :3], params)
            slab.update(wrench_tcp=w_tcp, wrench_world=w_world, stiffness=k)
            slab["virtual_target"] = virtual_target(slab["tcp_pos"], w_world[:, :3], k)
            return slab

        root = _root(ds.attrs)
        if isinstance(root.get("ingest_config"), dict):
            root["ingest_config"] = {**root["ingest_config"], "ft_calibration": asdict(calibration)}
        root["history"] = _history(ds.attrs, "recompute", token, ft_calibration_after=asdict(calibration))
        sources = []
        for i, prov in enumerate(episodes):
            prov["wrench"] = {**prov.get("wrench", {}), **new_corr.as_dict(), "recomputed_utc": _utc_now()}
            sources.append((ds, i, prov))
        _build(new, sources, root, hook, transform=recompute, progress=_progress())
        lines = [
            f"{path}: wrench, stiffness and virtual_target recomputed with the calibration for {ds.n_episodes} episodes"
        ]
        return OpResult(path, lines, ds.n_episodes)

    return _InPlace(path, "recompute", hook).run(body)


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


# --------------------------------------------------------------------------------------------
# Checks


def _identity(prov: dict[str, Any]) -> tuple[Any, str]:
    """What makes two episodes the same: the source's sha256 and the segment cut from it."""
    return prov.get("sha256") or prov.get("source"), json.dumps(prov.get("segment"), sort_keys=True)


def _refuse_same(src: Path, out: Path) -> None:
    s, o = src.resolve(), out.resolve()
    if s == o or s in o.parents or o in s.parents:
        raise DatasetError(f"{out}: is, contains or lies inside the input {src}; choose another --out")


def _check_mergeable(a: Any, b: Any) -> None:
    cfg_a, cfg_b = a.attrs.get("ingest_config") or {}, b.attrs.get("ingest_config") or {}
    rate_a, rate_b = cfg_a.get("rate_hz"), cfg_b.get("rate_hz")
    if rate_a != rate_b:
        raise DatasetError(f"{b.path}: grid rate {rate_b} Hz, {a.path} has {rate_a} Hz; datasets of one rate only")
    # Frames of another size are resized below; frames decoded another way would differ silently.
    scaled_a, scaled_b = stored_scaled_decode(cfg_a), stored_scaled_decode(cfg_b)
    if scaled_a != scaled_b:
        raise DatasetError(
            f"{b.path}: jpeg_scaled_decode {scaled_b}, {a.path} has {scaled_a}; "
            "ingest both with --jpeg-scaled-decode or both with --no-jpeg-scaled-decode"
        )
    if (a.attrs.get("stiffness_params") or {}) != (b.attrs.get("stiffness_params") or {}):
        raise DatasetError(
            f"{b.path}: stiffness parameters {b.attrs.get('stiffness_params')} differ from {a.path}'s "
            f"{a.attrs.get('stiffness_params')}; run `irdp-data recompute` on one of them first"
        )
    if set(a.arrays) != set(b.arrays):
        raise DatasetError(f"{b.path}: arrays {sorted(b.arrays)}, {a.path} has {sorted(a.arrays)}")
    for k, arr in a.arrays.items():
        other = b.arrays[k]
        if arr.ndim != other.ndim or (arr.ndim != 4 and arr.shape[1:] != other.shape[1:]):
            raise DatasetError(f"{b.path}: {k} rows have shape {other.shape[1:]}, {a.path} has {arr.shape[1:]}")
