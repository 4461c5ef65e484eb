"""Object lexicon (``encoders.lexicon``; not in the paper): how an object's name is written before the text
encoder reads it.

The scorer grounds an instruction through what its words say about how the target looks (the attribute
heads name its colour and category). Most names say it ("the blue block"), but a brand does not: MiniLM
(no vision-language pretraining) puts "7up can" no nearer "green can" than "red can", so a held-out
"7up can" is a stranger whatever the image shows. A deployment knows its objects; the lexicon says how each
one looks, as the phrase that replaces its name::

    encoders:
      lexicon: {"7up can": "green 7up can", "coke can": "red coke can"}

``apply_lexicon("put the 7up can in the bowl", ...)`` -> "put the green 7up can in the bowl". Names match
whole words, case-insensitively, longest first; a name already written as its phrase is left as it is, so
the rewrite is idempotent. The same rewrite runs in training and at inference (``FeatureExtractor.text``),
and the lexicon is part of a checkpoint's config; ``PMAPScorer.extend_lexicon`` adds entries for objects
the model never saw, without retraining.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

from reranker.errors import InvalidInputError

MAX_ENTRY_CHARS = 200


def check_lexicon(lexicon: object, *, where: str = "lexicon") -> dict[str, str]:
    """A validated copy of ``lexicon``: a mapping of non-empty names to phrases that contain the name (so the
    rewrite keeps what the instruction said and only adds to it)."""
    if lexicon is None:
        return {}
    if not isinstance(lexicon, Mapping):
        raise InvalidInputError(f"{where} must be a mapping of object names to phrases; got {type(lexicon).__name__}")
    out: dict[str, str] = {}
    for name, phrase in lexicon.items():
        if not isinstance(name, str) or not isinstance(phrase, str):
            raise InvalidInputError(f"{where}: names and phrases must be strings; got {name!r}: {phrase!r}")
        key, value = " ".join(name.split()), " ".join(phrase.split())
        if not key or not value or len(value) > MAX_ENTRY_CHARS:
            raise InvalidInputError(f"{where}: entry {name!r}: {phrase!r} must be a non-empty name and a phrase of "
                                    f"1 to {MAX_ENTRY_CHARS} characters")
        if _pattern([key]).search(value) is None:
            raise InvalidInputError(f"{where}: the phrase {phrase!r} must contain the name {name!r} (it replaces "
                                    f"the name, e.g. {{'7up can': 'green 7up can'}})")
        if key.lower() in (k.lower() for k in out):
            raise InvalidInputError(f"{where}: the name {name!r} appears twice (names are case-insensitive)")
        out[key] = value
    return out


def _pattern(names: list[str]) -> re.Pattern[str]:
    names = sorted(names, key=len, reverse=True)  # "green block" before "block"
    return re.compile(r"(?<!\w)(" + "|".join(re.escape(n).replace(r"\ ", r"\s+") for n in names) + r")(?!\w)",
                      re.IGNORECASE)


def apply_lexicon(text: str, lexicon: Mapping[str, str]) -> str:
    """``text`` with every whole-word occurrence of a lexicon name written as its phrase (see the module
    docstring); ``text`` itself when the lexicon is empty or names nothing in it."""
    if not lexicon:
        return text
    lower = {k.lower(): v for k, v in lexicon.items()}
    phrases = _pattern(list(lexicon.values()))
    spans = [m.span() for m in phrases.finditer(text)]  # already written as a phrase: left as it is

    def rewrite(m: re.Match[str]) -> str:
        if any(a <= m.start() and m.end() <= b for a, b in spans):
            return m.group(0)
        return lower[" ".join(m.group(0).split()).lower()]

    return _pattern(list(lexicon)).sub(rewrite, text)
