"""What an effect is, and the context it is built in.

An effect is one piece of physics or geometry a scene may call for.  It says

* whether the scene calls for it (``active(scene)``);
* which products it needs and which it provides (``needs(scene)``, ``provides(scene)``: names such
  as "surface", "entry", "conduction_rows"; a product named "term:<name>" is a term that acts at
  every step, see stepping.SourceTerm and stepping.StateTerm);
* optionally the scene table it owns (``table``, with its keys in ``schema``, in the form of
  scene.SCHEMA), so a new effect brings its own scene keys;
* how to build its products from the ones it needs (``build(ctx)`` returns {name: value} for
  exactly the names it provides).

Adding an effect: write its module here (one class) and add one line to effects/__init__.py that
imports the module; the class registers itself.

The problem builder (sphpetsc/problem.py) runs the active effects in dependency order and checks
every need against what the others provide; an effect reads only what it declared
(``ctx[name]`` refuses anything else), so the data flow between effects is written down.
"""

from __future__ import annotations

from dataclasses import dataclass, field


REGISTERED = []     # the effect classes, in the order their modules are imported by effects/__init__.py


class Effect:
    name = "effect"
    table: str | None = None
    schema: dict = {}

    def __init_subclass__(cls, **kwargs):
        """An effect of this package registers itself when its module is imported (one line in
        effects/__init__.py); effect classes elsewhere (a test's, a user's) do not."""
        super().__init_subclass__(**kwargs)
        if cls.__module__.startswith(__package__ + "."):
            REGISTERED.append(cls)

    @staticmethod
    def active(scene) -> bool:
        return True

    def needs(self, scene) -> tuple:
        return ()

    def provides(self, scene) -> tuple:
        return ()

    def label(self, scene) -> str:
        """The name the run's summary lists (may say which variant the scene chose)."""
        return self.name

    def build(self, ctx: "BuildContext") -> dict:
        raise NotImplementedError


@dataclass(frozen=True)
class BuildContext:
    """What an effect is built from: the scene, the particles, this rank's rows and their halo,
    and the products it declared it needs."""
    scene: object
    particles: object
    layout: object
    comm: object                  # mpi4py communicator
    local_ids: object             # owned particles (row order), then the halo within the support
    effect: str
    products: dict = field(repr=False)
    allowed: frozenset = frozenset()

    def __getitem__(self, name):
        if name not in self.allowed:
            raise KeyError(f"effect {self.effect!r} reads {name!r} without declaring it in needs()")
        return self.products[name]

    @property
    def owned(self):
        return self.layout.owned
