"""The catalogue of candidate missing effects, one small module per family.

Each effect is a small object (``mkm_ros.model.extended.Effect``): a meaning, parameters with
units, bounds and a one-line justification, a reference, and a force law or a signal
transform. ``library()`` lists them in a fixed order; ``get(name)`` finds one.
"""
from __future__ import annotations

from mkm_ros.diagnosis.effects.detach import DetachingMass
from mkm_ros.diagnosis.effects.load_path import SecondLoadPath
from mkm_ros.diagnosis.effects.mode import StructuralMode
from mkm_ros.diagnosis.effects.rate import RateDependentDamping
from mkm_ros.diagnosis.effects.stiffness import CrushForcePlateau, ProgressiveStiffness
from mkm_ros.diagnosis.effects.timing import TimeOffset
from mkm_ros.diagnosis.effects.unloading import PlasticUnloading
from mkm_ros.errors import InputError
from mkm_ros.model.extended import Effect

LIBRARY: tuple[Effect, ...] = (PlasticUnloading(), ProgressiveStiffness(), CrushForcePlateau(),
                               RateDependentDamping(), TimeOffset(), SecondLoadPath(),
                               StructuralMode(), DetachingMass())


def library() -> tuple[Effect, ...]:
    """All candidate effects, in a fixed order."""
    return LIBRARY


def get(name: str) -> Effect:
    """Return the library effect called ``name`` (InputError naming the known ones otherwise)."""
    for effect in LIBRARY:
        if effect.name == name:
            return effect
    raise InputError(f"effects: unknown effect '{name}' (known: "
                     f"{', '.join(e.name for e in LIBRARY)})")
