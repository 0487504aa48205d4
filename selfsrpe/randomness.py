"""Explicit randomness: per-item generators derived with ``numpy.random.SeedSequence``.

An estimate must not depend on what was estimated before it (which scenes, in which order, or
a subset of them). So no estimator carries a generator across scenes: each item — a view, or one
instance of a view — gets fresh generators from ``SeedSequence([seed, scene_index, view_index
(, instance_id)])``, and nothing here or in the model ever draws from numpy's or torch's global
random state.

``require_generator`` is the check the model's sampling APIs make before they draw: a missing
generator is an error naming the caller, never a silent fall-back to ``torch``'s global one.
"""

from __future__ import annotations

import numpy as np
import torch


def item_seed_sequence(seed: int, *keys: int) -> np.random.SeedSequence:
    """``SeedSequence([seed, *keys])`` for one item, e.g. ``(seed, scene_index, view_index)``.

    Every entry must be a non-negative integer (SeedSequence's entropy); a bad one is named.
    """
    entropy = [seed, *keys]
    for position, value in enumerate(entropy):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
            what = "seed" if position == 0 else f"key {position - 1}"
            raise ValueError(f"item seed: {what} = {value!r}; accepted a non-negative integer")
    return np.random.SeedSequence([int(v) for v in entropy])


def item_generators(seed: int, *keys: int, device: str | torch.device = "cpu"
                    ) -> tuple[np.random.Generator, torch.Generator]:
    """A numpy Generator and a torch Generator (on ``device``) for one item, independent streams
    spawned from ``item_seed_sequence(seed, *keys)``."""
    numpy_child, torch_child = item_seed_sequence(seed, *keys).spawn(2)
    generator = torch.Generator(device=device)
    generator.manual_seed(int(torch_child.generate_state(1, np.uint64)[0]))
    return np.random.default_rng(numpy_child), generator


def item_rng(seed: int, *keys: int) -> np.random.Generator:
    """The numpy Generator of ``item_generators(seed, *keys)`` (same stream), without torch."""
    numpy_child, _ = item_seed_sequence(seed, *keys).spawn(2)
    return np.random.default_rng(numpy_child)


def require_generator(generator: torch.Generator | None, caller: str) -> torch.Generator:
    """``generator`` itself; a ValueError naming ``caller`` when it is None (no global RNG)."""
    if generator is None:
        raise ValueError(f"{caller}: pass a torch.Generator (generator=...); randomness is explicit and "
                         "torch's global generator is never used")
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"{caller}: generator must be a torch.Generator, got {type(generator).__name__}")
    return generator
