"""Numbers in, at the public boundary: the conversions every entry point shares.

``np.asarray(x, dtype=np.float64)`` accepts too much: numeric strings (``"0.5"`` becomes 0.5), complex
arrays (the imaginary part is dropped with a warning), booleans, and it fails with numpy's or torch's
own errors on ragged lists, dicts or tensors that require grad. ``real_array`` refuses all of these with
a project error that says what was passed and what is valid, and converts torch tensors (any device,
with or without grad) to numpy first. ``check_text`` refuses what cannot be an instruction.
"""

from __future__ import annotations

import unicodedata

import numpy as np

from reranker.errors import InvalidInputError, RerankerError

_KIND_NAMES = {"c": "complex numbers", "U": "strings", "S": "bytes", "O": "Python objects", "b": "booleans",
               "M": "datetimes", "m": "time deltas", "V": "raw records"}
REAL_KINDS = "iuf"  # signed and unsigned integers, floats
VISIBLE_CATEGORIES = "LNPS"  # Unicode letters, numbers, punctuation, symbols: what a reader can see


def is_torch_tensor(x) -> bool:
    """True for a ``torch.Tensor`` (checked without importing torch)."""
    return type(x).__module__.startswith("torch") and hasattr(x, "detach") and hasattr(x, "numpy")


def to_numpy(x):
    """A torch tensor as a numpy array (detached, on the CPU); anything else unchanged."""
    return x.detach().cpu().numpy() if is_torch_tensor(x) else x


def real_array(x, *, name: str, expect: str, error: type[RerankerError] = InvalidInputError) -> np.ndarray:
    """``x`` as a float64 numpy array, if it holds real numbers (integers or floats) only.

    Raises ``error`` naming ``name`` and ``expect`` (what is valid, e.g. "a (T, 8) float array") for
    strings, bytes, mappings, sets, None, ragged nesting, and arrays of complex numbers, strings,
    booleans or objects. Shapes and values are the caller's to check.
    """
    if x is None or isinstance(x, (str, bytes, dict, set, frozenset)):
        raise error(f"{name} must be {expect}; got {type(x).__name__}"
                    + (f" {x[:40]!r}" if isinstance(x, (str, bytes)) else ""))
    x = to_numpy(x)
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as e:  # ragged nesting, objects that refuse conversion
        raise error(f"{name} must be {expect}; got a {type(x).__name__} that is not a regular array: {e}") from e
    if a.dtype.kind not in REAL_KINDS:
        what = _KIND_NAMES.get(a.dtype.kind, f"dtype {a.dtype}")
        raise error(f"{name} must be {expect} of real numbers; got an array of {what} (dtype {a.dtype})")
    return a.astype(np.float64, copy=False)


def check_text(text, *, name: str = "text", max_chars: int = 1000) -> str:
    """An instruction: a ``str`` of at most ``max_chars`` characters, valid Unicode (no lone surrogates),
    with at least one visible character (letter, number, punctuation or symbol)."""
    if not isinstance(text, str):
        raise InvalidInputError(f"{name} must be a str; got {type(text).__name__}")
    if len(text) > max_chars:
        raise InvalidInputError(f"{name} has {len(text)} characters; at most {max_chars} are accepted")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:
        raise InvalidInputError(f"{name} is not valid Unicode: {e.reason} at position {e.start} "
                                f"({text[e.start]!r}); pass the instruction as ordinary text") from None
    if not any(unicodedata.category(c)[0] in VISIBLE_CATEGORIES for c in text):
        raise InvalidInputError(f"{name} is empty (it has {len(text)} characters, none of them visible: "
                                "spaces, control or zero-width characters only); pass the instruction, "
                                "e.g. 'put the coke can in the bowl'")
    return text
