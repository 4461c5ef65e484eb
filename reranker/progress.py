"""One progress bar per long job: the per-call bars of other libraries are silenced while it runs.

LeRobot's dataset writer prints Hugging Face ``datasets`` bars ("Map: 100% 27/27") for every saved episode, so
a recording of 2,000 episodes buried its own progress under 4,000 lines. ``quiet_library_bars()`` turns the
bars of ``datasets`` and ``huggingface_hub`` off for the duration of a job and restores them after; the job
shows one ``tqdm`` bar of its own (``lerobot-record``: episodes, ``generate-dataset``: samples).
"""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def quiet_library_bars():
    """``datasets`` and ``huggingface_hub`` progress bars off inside the block (their state restored after)."""
    # datasets and the Hub client are imported where they are used (ARCHITECTURE.md)
    import datasets
    from huggingface_hub.utils import are_progress_bars_disabled, disable_progress_bars, enable_progress_bars

    ds_on, hub_on = datasets.is_progress_bar_enabled(), not are_progress_bars_disabled()
    datasets.disable_progress_bars()
    disable_progress_bars()
    try:
        yield
    finally:
        if ds_on:
            datasets.enable_progress_bars()
        if hub_on:
            enable_progress_bars()
