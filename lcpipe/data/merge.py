"""New dataset versions from existing ones: ``merge`` several into one, ``split`` anew.

Published datasets are immutable (their ``dataset_id`` is a content hash and teammates cache
them by it), so both write a **new dataset folder** and never touch their inputs. Shard files are
hard-linked into it when the filesystem allows (they are never modified in place: ``recover``
writes a new file and renames it), copied otherwise; either way each one's sha256 is checked
against its manifest on the way.

Merge
    Shards are taken in the order of the inputs, each input's in its manifest order; a shard whose
    sha256 was already taken (the same file in two inputs) is counted once. They are renumbered
    ``0, 1, …`` (``shards/shard_00000.mcap``, …): shard indices must be unique because the replay
    loader's global episode ids use them. Each keeps the index its split and episode ids were made
    with as ``split_index`` (the ``shard_index`` of its own metadata, so its train/eval split does
    not change), and its provenance as ``source`` (dataset id, name, version, original shard index
    and file, behaviour policy). Inputs of another format version are refused (``load_manifest``
    already refuses what this lcpipe cannot read). Inputs with different ``eval_fraction`` are
    refused unless one is chosen (``eval_fraction=``): a merge must not silently change a split.

    Shards made with **different configs** may be merged (e.g. dense and sparse traffic for one
    training set): each shard then records its ``config_hash``, the manifest's ``configs`` maps
    every hash to its config, the top-level ``config``/``config_hash`` are the first input's, and
    ``lcpipe dataset info`` lists the configs with their shard counts. A dataset of one config is
    written exactly like one ``simulate`` made.

Split
    Rewrites the split fraction (the rule, by episode, stays ``SPLIT_RULE``) into a new dataset:
    same shards, ``eval_fraction`` changed, ``version`` bumped (or given), ``derived_from`` naming
    the dataset it came from; its ``dataset_id`` changes because it covers the fraction. In place
    is refused: a dataset teammates may hold must not change under its id.

Both are deterministic: the same inputs give the same manifest (but for ``created``) and id.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import lcpipe
from lcpipe.errors import DatasetError

from .dataset import (
    DEFAULT_EVAL_FRACTION,
    MANIFEST_NAME,
    SHARDS_DIR,
    SPLIT_RULE,
    Manifest,
    ShardEntry,
    dataset_id,
    load_manifest,
    sha256_file,
    with_shards,
    write_manifest,
)
from .schemas import FORMAT_VERSION


def link_or_copy(src: Path, dst: Path, sha256: str | None = None) -> None:
    """Hard-link ``src`` to ``dst`` (copy across filesystems), checking its sha256 first."""
    if sha256 is not None:
        digest = sha256_file(src)
        if digest != sha256:
            raise DatasetError(
                f"{src}: sha256 {digest} does not match its manifest's {sha256}; run "
                "`lcpipe dataset verify` (and `recover`) on that dataset first"
            )
    tmp = dst.with_name(dst.name + ".copying")
    if tmp.exists():
        tmp.unlink()
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _new_folder(out: Path, overwrite: bool, inputs: Sequence[Path]) -> None:
    for src in inputs:
        if out.resolve() == src.resolve():
            raise DatasetError(
                f"{out}: is one of the inputs; published datasets are immutable, write the new "
                "version to another folder"
            )
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not overwrite:
            raise DatasetError(f"{out}: already exists; choose another folder or --overwrite")
        if not (out / MANIFEST_NAME).exists():
            raise DatasetError(f"{out}: is not empty and not a dataset; refusing to delete it")
        shutil.rmtree(out)
    (out / SHARDS_DIR).mkdir(parents=True, exist_ok=True)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _ref(m: Manifest) -> dict[str, Any]:
    return {"dataset_id": m.dataset_id, "name": m.name, "version": m.version}


@dataclasses.dataclass
class MergeReport:
    """What ``merge`` wrote."""

    out: Path
    manifest: Manifest
    shards_taken: int
    duplicates: list[str]  # "<input>/<file>" of shards skipped as already taken
    configs: int


def merge_datasets(
    inputs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    *,
    name: str | None = None,
    version: str = "1",
    eval_fraction: float | None = None,
    overwrite: bool = False,
) -> MergeReport:
    """Merge the datasets ``inputs`` into the new dataset ``out`` (see the module docstring)."""
    folders = [Path(p) for p in inputs]
    if not folders:
        raise DatasetError("merge: give at least one dataset")
    manifests = [load_manifest(f) for f in folders]
    versions = {m.format_version for m in manifests}
    if versions != {FORMAT_VERSION}:
        raise DatasetError(f"merge: inputs of format versions {sorted(versions)}; convert first")
    fractions = sorted({m.eval_fraction for m in manifests})
    if eval_fraction is None:
        if len(fractions) > 1:
            pairs = zip(folders, manifests, strict=True)
            listing = ", ".join(f"{f}: {m.eval_fraction}" for f, m in pairs)
            raise DatasetError(
                f"merge: the inputs split with different eval fractions ({listing}); pass "
                "--eval-fraction to choose one (it changes the split of the others)"
            )
        eval_fraction = fractions[0]
    if not 0.0 <= eval_fraction <= 1.0:
        raise DatasetError(f"merge: eval_fraction={eval_fraction} must be within [0, 1]")
    out = Path(out)
    _new_folder(out, overwrite, folders)
    taken: dict[str, str] = {}
    duplicates: list[str] = []
    entries: list[ShardEntry] = []
    configs: dict[str, dict[str, Any]] = {}
    for folder, m in zip(folders, manifests, strict=True):
        for s in m.shards:
            where = f"{folder}/{s.file}"
            if s.sha256 in taken:
                duplicates.append(where)
                continue
            taken[s.sha256] = where
            k = len(entries)
            rel = f"{SHARDS_DIR}/shard_{k:05d}.mcap"
            link_or_copy(folder / s.file, out / rel, s.sha256)
            shard_hash = m.shard_config_hash(s)
            configs.setdefault(shard_hash, m.shard_config(s))
            source = s.source or {
                **_ref(m),
                "shard_index": s.shard_index,
                "file": s.file,
                "behaviour_policy": m.behaviour_policy,
            }
            entries.append(
                dataclasses.replace(
                    s,
                    file=rel,
                    shard_index=k,
                    split_index=None if s.split_key == k else s.split_key,
                    config_hash=shard_hash,
                    source=source,
                )
            )
    first = manifests[0]
    mixed = len(configs) > 1
    if not mixed:
        entries = [dataclasses.replace(e, config_hash=None) for e in entries]
    policies = sorted({str(e.source.get("behaviour_policy")) for e in entries if e.source})
    manifest = Manifest(
        format_version=FORMAT_VERSION,
        name=name or out.name,
        version=str(version),
        created=_now(),
        lcpipe_version=lcpipe.__version__,
        config=first.config,
        config_hash=first.config_hash,
        behaviour_policy=policies[0] if len(policies) == 1 else " + ".join(policies),
        eval_fraction=float(eval_fraction),
        split_rule=SPLIT_RULE,
        seeds=[],
        shards=[],
        dataset_id=dataset_id([]),
        configs=configs if mixed else {},
        derived_from=[{"how": "merge", **_ref(m)} for m in manifests],
    )
    manifest = with_shards(manifest, entries)
    write_manifest(out, manifest)
    return MergeReport(out, manifest, len(entries), duplicates, len(configs))


def _bump(version: str) -> str:
    """The next version: ``"1"`` → ``"2"``, ``"1.3"`` → ``"1.4"``, ``"beta"`` → ``"beta.1"``."""
    head, _, last = version.rpartition(".")
    if last.isdigit():
        return f"{head}.{int(last) + 1}" if head else str(int(last) + 1)
    return f"{version}.1"


@dataclasses.dataclass
class SplitReport:
    """What ``split`` wrote: the new dataset and its episodes per split."""

    out: Path
    manifest: Manifest
    episodes: dict[str, int]


def split_counts(manifest: Manifest) -> dict[str, int]:
    """Episodes per split. Episode ids of a shard are 1…``episodes`` (the simulator numbers them
    in order); a recovered shard's partial episodes are counted where their ids fall."""
    out = {"train": 0, "eval": 0}
    for s in manifest.shards:
        ids = np.arange(1, s.episodes + 1, dtype=np.uint64)
        n_eval = int(np.count_nonzero(manifest.is_eval_entry(s, ids))) if len(ids) else 0
        out["eval"] += n_eval
        out["train"] += len(ids) - n_eval
    return out


def split_dataset(
    path: str | os.PathLike[str],
    eval_fraction: float,
    out: str | os.PathLike[str] | None,
    *,
    name: str | None = None,
    version: str | None = None,
    overwrite: bool = False,
) -> SplitReport:
    """Write a new version of the dataset ``path`` split with ``eval_fraction`` into ``out``."""
    folder = Path(path)
    source = load_manifest(folder)
    if out is None:
        raise DatasetError(
            f"{folder}: published datasets are immutable (teammates hold them by dataset_id); "
            "write the re-split version to a new folder with --out"
        )
    if not 0.0 <= eval_fraction <= 1.0:
        raise DatasetError(f"{folder}: eval_fraction={eval_fraction} must be within [0, 1]")
    out = Path(out)
    _new_folder(out, overwrite, [folder])
    for s in source.shards:
        link_or_copy(folder / s.file, out / s.file, s.sha256)
    manifest = dataclasses.replace(
        source,
        name=name or source.name,
        version=version or _bump(source.version),
        created=_now(),
        lcpipe_version=lcpipe.__version__,
        eval_fraction=float(eval_fraction),
        split_rule=SPLIT_RULE,
        derived_from=[{"how": f"split eval_fraction={float(eval_fraction)!r}", **_ref(source)}],
    )
    manifest = with_shards(manifest, list(source.shards))
    write_manifest(out, manifest)
    return SplitReport(out, manifest, split_counts(manifest))


__all__ = [
    "DEFAULT_EVAL_FRACTION",
    "MergeReport",
    "SplitReport",
    "link_or_copy",
    "merge_datasets",
    "split_counts",
    "split_dataset",
]
