"""Where a database's run folders and artifacts lie on disk, and the check of an artifact against
its stored checksum before anything reads it.

A run's folder is stored relative to the run root (`runs.run_dir`, the run id) and so are its
artifacts (`artifacts.path`, such as `<run id>/train/checkpoints/policy.pt`): a database copied or
moved together with its runs folder finds its own files, never the original's. The run root is
`--run-root`, else `runs/` beside a SQLite file, else `./runs` (`default_run_root`). Rows that
migration 0005 found outside the run root it was given keep their absolute folder: read from
there, written only when the run root given contains it (`RunFiles.writable_run_dir`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError
from ballbot_lab.store.results import ArtifactRecord
from ballbot_lab.store.runs import RunRecord, add_run_event

TRUSTED_CHANGE = "trusted_changed_artifact"
"""The history entry (`runs.add_run_event`) of an artifact used although its checksum changed."""


def default_run_root(url: str | URL) -> Path:
    """The run root when none is given: `runs/` beside a SQLite file, else `./runs`."""
    sa_url = make_url(url)
    database = sa_url.database
    if (
        sa_url.get_backend_name() == "sqlite"
        and database
        and database != ":memory:"
        and not database.startswith("file:")
    ):
        return Path(database).resolve().parent / "runs"
    return Path.cwd() / "runs"


def sha256_of(path: Path) -> str:
    """The SHA-256 of a file, read in chunks."""
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


@dataclass(frozen=True)
class TrustedChange:
    """An artifact used although its file no longer has the checksum the run stored."""

    run_id: str
    name: str
    path: Path
    stored: str
    found: str

    def detail(self, action: str) -> str:
        return (
            f"{action} used artifact {self.name} ({self.path}) with sha256 {self.found}, not the stored "
            f"{self.stored} (--trust-changed-artifacts)"
        )


class RunFiles:
    """The files of a database's runs under one run root, each artifact checked before it is read.

    `trust_changed`: an artifact whose file changed since its run stored its checksum is used anyway
    and listed in `trusted` (for the run's history, `record_trusted`), instead of refused.
    """

    def __init__(self, root: Path, *, trust_changed: bool = False) -> None:
        self.root = Path(os.path.abspath(root))
        self.trust_changed = trust_changed
        self.trusted: list[TrustedChange] = []

    def _below(self, base: Path, stored: str, what: str) -> Path:
        path = Path(os.path.normpath(base / stored))
        if not path.is_relative_to(base):
            raise UserError(f"{what} {stored!r} stored in the database leads out of {base}; refusing to use it")
        return path

    def run_dir(self, run: RunRecord) -> Path:
        """The run's folder, to read from (also for a run whose absolute folder is outside the root)."""
        if run.run_dir is None:
            return self.root / run.id
        if Path(run.run_dir).is_absolute():
            return Path(run.run_dir)
        return self._below(self.root, run.run_dir, f"run {run.id}'s folder")

    def writable_run_dir(self, run: RunRecord) -> Path:
        """The run's folder, to write into: refused (UserError) unless it lies under the run root."""
        folder = self.run_dir(run)
        if not Path(os.path.normpath(folder)).is_relative_to(self.root):
            raise UserError(
                f"run {run.id}'s folder {folder} is outside the run root {self.root}, and nothing is written "
                f"outside it: pass --run-root {folder.parent} to write there"
            )
        return folder

    def stored_path(self, path: Path) -> str:
        """What the database stores for a file or folder under the run root (an artifact's path, a
        run's folder): its path relative to the root; ValueError for one outside it."""
        return Path(os.path.normpath(path)).relative_to(self.root).as_posix()

    def artifact_path(self, run: RunRecord, artifact: ArtifactRecord) -> Path:
        """Where a stored artifact's file is: below the run root (or, for a run whose folder is kept
        absolute, below the root that folder was written under)."""
        base = self.root
        if run.run_dir is not None and Path(run.run_dir).is_absolute():
            base = Path(run.run_dir).parent
        return self._below(base, artifact.path, f"artifact {artifact.name}'s path")

    def verified(self, run: RunRecord, artifact: ArtifactRecord) -> Path:
        """The artifact's file, once its SHA-256 is the stored one.

        A missing file, or one with another checksum, is a UserError naming the file and both
        checksums; with `trust_changed` the changed file is used and listed in `trusted`.
        """
        path = self.artifact_path(run, artifact)
        if not path.is_file():
            raise UserError(
                f"artifact {artifact.name} of run {run.id}: {path} is missing (run root {self.root}; "
                "--run-root names another)"
            )
        found = sha256_of(path)
        if found != artifact.sha256:
            if not self.trust_changed:
                raise UserError(
                    f"artifact {artifact.name} of run {run.id}: {path} has sha256 {found}, not the checksum the run "
                    f"stored ({artifact.sha256}): the file changed since; pass --trust-changed-artifacts to use it "
                    "anyway (recorded in the run's history)"
                )
            self.trusted.append(TrustedChange(run.id, artifact.name, path, artifact.sha256, found))
        return path

    def verify(self, run: RunRecord, artifacts: Iterable[ArtifactRecord], names: Iterable[str]) -> dict[str, Path]:
        """`verified` for each stored artifact among `names` (those the run did not store are
        skipped); their files by name."""
        wanted = set(names)
        return {a.name: self.verified(run, a) for a in artifacts if a.name in wanted}


def default_files(session: Session) -> RunFiles:
    """The files of the database behind `session` under its default run root (`default_run_root`)."""
    return RunFiles(default_run_root(session.get_bind().engine.url))


def record_trusted(session: Session, files: RunFiles, action: str) -> None:
    """Write each change `files` let through into its run's history (`action`: what used it)."""
    for change in files.trusted:
        add_run_event(session, change.run_id, TRUSTED_CHANGE, change.detail(action))
