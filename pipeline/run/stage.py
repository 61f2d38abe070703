"""The stage interface: what a pipeline stage declares and what it is given when it runs.

A stage is a class with a name, a version that is bumped by hand when its outputs change
meaning, the stages it needs, a frozen dataclass of typed options (its config section) and a
``run`` method. The runner (:mod:`pipeline.run.runner`) decides whether a stage must run, gives it
a temporary directory to write into, and moves that directory into place when it is complete.

Example
-------
>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class EchoConfig:
...     word: str = "hello"
>>> class Echo(Stage):
...     name = "echo"; version = 1; needs = (); Config = EchoConfig
...     def run(self, ctx):
...         (ctx.out / "echo.txt").write_text(ctx.config.word)
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from tqdm import tqdm

if TYPE_CHECKING:
    from pipeline.core.config import Settings
    from pipeline.io.sidecar import Sidecar

#: The inputs a stage may declare in ``uses``; their file digests enter the stage key.
RESOURCES = ("image", "meta", "dem", "catalogue")


@dataclass(frozen=True)
class Outcome:
    """How a stage ended. ``no_fix`` stops the pipeline for this image with a reason.

    A stage that returns ``None`` from ``run`` ended ``ok``.
    """

    status: str = "ok"
    reason: str = ""

    @classmethod
    def ok(cls) -> Outcome:
        """The stage did its work."""
        return cls("ok", "")

    @classmethod
    def no_fix(cls, reason: str) -> Outcome:
        """The stage ran, but no fix can follow (e.g. no craters detected)."""
        return cls("no_fix", reason)

    def __bool__(self) -> bool:
        return self.status == "ok"


@dataclass
class StageContext:
    """What a running stage is given.

    Attributes
    ----------
    image_id : str
    image_path : Path
        The raw input image.
    meta_path : Path
        Its sidecar.
    sidecar : Sidecar
        The validated sidecar.
    config : object
        The stage's own typed config section (an instance of ``Stage.Config``).
    settings : Settings
        The whole resolved configuration (``settings.body``, ``.dem``, ``.catalogue``, ...).
    inputs : dict of str to Path
        The complete directory of each stage in ``needs`` (and of every earlier stage).
    out : Path
        The temporary directory the stage writes its files into.
    resources : dict of str to Path
        Resolved paths of the resources named in ``uses`` (``dem``, ``catalogue``, ...).
    log : logging.Logger
    show_progress : bool
        Whether progress bars are drawn.
    """

    image_id: str
    image_path: Path
    meta_path: Path
    sidecar: Sidecar
    config: Any
    settings: Settings
    inputs: dict[str, Path]
    out: Path
    resources: dict[str, Path] = field(default_factory=dict)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("selenofix"))
    show_progress: bool = False

    def progress(self, iterable: Iterable, **kwargs: Any) -> Iterator:
        """Wrap a long loop in a progress bar (drawn on stderr when the run shows progress)."""
        kwargs.setdefault("leave", False)
        return iter(tqdm(iterable, disable=not self.show_progress, **kwargs))


class Stage(abc.ABC):
    """Base class of a pipeline stage.

    Class attributes
    ----------------
    name : str
        The stage's name, also its config section and its directory name.
    version : int
        Bumped by hand when what the stage writes changes meaning.
    needs : tuple of str
        Stages whose outputs it reads.
    Config : type
        A frozen dataclass of typed options with defaults.
    uses : tuple of str
        Resources whose file digests enter the key, from :data:`RESOURCES`.
    """

    name: ClassVar[str] = ""
    version: ClassVar[int] = 1
    needs: ClassVar[tuple[str, ...]] = ()
    Config: ClassVar[type] = type(None)
    uses: ClassVar[tuple[str, ...]] = ("image", "meta")

    @classmethod
    def preflight(cls, config: Any, sidecar: Sidecar) -> None:
        """Check, before anything is written, what the config section alone cannot say is
        wrong on this machine or with this image (a backend that is not installed, a table
        entry that does not exist, an image too large); raise
        :class:`~pipeline.core.errors.InputError` (a ``ConfigError`` for a setting). The runner
        calls it, with the image's validated sidecar, for each stage it will compute; by
        default nothing is checked."""
        return None

    @abc.abstractmethod
    def run(self, ctx: StageContext) -> Outcome | None:
        """Compute the stage's outputs into ``ctx.out``; return an :class:`Outcome` or None."""
