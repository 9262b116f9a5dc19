"""The episodes a drive job has finished, on disk as they finish, so that a job stopped
part-way (Ctrl-C, a killed process, a machine gone, a plugin that raised) goes on where it
stopped when run again with the same config in the same output folder.

A full test protocol can take hours on a laptop CPU; without this, a stop loses all of it,
as the record is written once, at the end. The journal is the folder ``partial/`` beside
the record::

    partial/job.json        what the episodes depend on: the config, the plugins' versions
    partial/00012.json      episode 12 of the plan: its plan entry, its row, the git commit
    partial/00012.npz       its per-frame series

Each file is written atomically, so a stop leaves whole episodes only. Episodes are
deterministic given the config and their plan entry (their seeds derive from it), so a
resumed job writes the record an uninterrupted one would, up to timings.

A newer tocd-bench may have config keys that the journal's job did not know. Such a key
at its default leaves the episodes as they were (an option is added so that, off, nothing
changes), so the journal stays this job's; set to anything else, it is another job.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from tocd_bench.report.results import atomic_write, to_json, write_npz
from tocd_bench.report.tables import flatten

JOURNAL_DIR = "partial"
_JOB = "job.json"

# config keys that change how a job runs, not what it finds
RESULT_INDEPENDENT = ("eval.workers", "progress")


class JournalError(ValueError):
    """A journal that does not belong to this job, or cannot be read."""


def job_identity(config: dict[str, Any], plugin_versions: dict[str, Any]) -> dict[str, Any]:
    """What a job's episodes depend on: its resolved config without
    :data:`RESULT_INDEPENDENT` keys, and the plugins' versions (checkpoint hashes)."""
    flat = {k: v for k, v in flatten(config).items() if k not in RESULT_INDEPENDENT}
    return json.loads(to_json({"config": flat, "plugins": plugin_versions}))


class EpisodeJournal:
    """Finished episodes of one drive job, by index in its plan.

    Parameters
    ----------
    folder : Path
        The job's output folder; the journal is ``folder/partial``.
    identity : dict
        :func:`job_identity` of the job. A journal left by another identity is refused
        (:class:`JournalError`): its episodes are not this job's.
    plan : list[dict]
        The job's episodes (town, route, weather, repetition), in order.
    git_commit : str or None
        The code driving this job's episodes, kept with each one.
    defaults : dict or None
        The flattened default config of the job's plugins and schema: a key the journal
        lacks is accepted at this value (:attr:`added_keys` lists them after :meth:`load`).
    """

    def __init__(self, folder: Path, identity: dict[str, Any], plan: list[dict[str, Any]],
                 git_commit: str | None, defaults: dict[str, Any] | None = None) -> None:
        self.dir = Path(folder) / JOURNAL_DIR
        self.identity, self.plan, self.git_commit = identity, plan, git_commit
        self.defaults = json.loads(to_json(defaults or {}))
        self.added_keys: list[str] = []

    def _fail(self, what: str) -> JournalError:
        return JournalError(f"{self.dir} {what}: remove that folder to start the job afresh, "
                            "or give this job another output folder (hydra.run.dir=...)")

    def load(self) -> tuple[dict[int, dict[str, Any]], list[str | None]]:
        """The episodes already driven, ``{plan index: row with its "frames"}``, and the
        commits that drove them. A journal without episodes is started afresh for this job."""
        job_file = self.dir / _JOB
        entries = sorted(self.dir.glob("[0-9]*.json"))
        if not entries:
            self.dir.mkdir(parents=True, exist_ok=True)
            atomic_write(job_file, (to_json(self.identity, indent=1) + "\n").encode())
            return {}, []
        try:
            saved = json.loads(job_file.read_text())
        except (OSError, ValueError) as exc:
            raise self._fail(f"holds an unreadable {_JOB} ({exc})") from exc
        changed = self._first_difference(saved)
        if changed:
            raise self._fail(f"holds episodes of another job ({changed})")
        done: dict[int, dict[str, Any]] = {}
        commits: list[str | None] = []
        for entry in entries:
            index = int(entry.stem)
            try:
                item = json.loads(entry.read_text())
                with np.load(entry.with_suffix(".npz")) as npz:
                    frames = {k: npz[k] for k in npz.files}
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                raise self._fail(f"holds an unreadable episode {entry.name} ({exc})") from exc
            if index >= len(self.plan) or item.get("plan") != self.plan[index]:
                raise self._fail(f"holds episode {index} of another plan")
            done[index] = {**item["row"], "frames": frames}
            commits.append(item.get("git_commit"))
        return done, commits

    def _first_difference(self, saved: dict[str, Any]) -> str | None:
        self.added_keys = []
        for part in ("plugins", "config"):
            a, b = flatten(saved.get(part, {})), flatten(self.identity[part])
            for key in sorted(set(a) | set(b)):
                if (part == "config" and key not in a and key in self.defaults
                        and b[key] == self.defaults[key]):
                    self.added_keys.append(key)
                    continue
                if a.get(key, "<unset>") != b.get(key, "<unset>"):
                    name = key if part == "config" else f"plugin {key}"
                    return f"{name} was {a.get(key, '<unset>')!r}, is {b.get(key, '<unset>')!r}"
        return None

    def add(self, index: int, row: dict[str, Any]) -> None:
        """Keep episode ``index``'s finished ``row`` (its ``"frames"`` in a .npz beside)."""
        stem = self.dir / f"{index:05d}"
        write_npz(stem.with_suffix(".npz"), row["frames"])
        body = {k: v for k, v in row.items() if k != "frames"}
        item = {"plan": self.plan[index], "row": body, "git_commit": self.git_commit}
        # the .json last: it is what marks the episode as done; not strict, so that a
        # NaN in a row reads back as the float it was
        atomic_write(stem.with_suffix(".json"), to_json(item, strict=False).encode())

    def remove(self) -> None:
        """Drop the journal, once the job's record holds all it had."""
        shutil.rmtree(self.dir, ignore_errors=True)
