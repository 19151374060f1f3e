"""Questionnaire items as data, and the check every answer passes before it is stored.

An online study asks its questions after chosen blocks and at the end (``coplay.online.study_file``). Each item is
one of six kinds, written in the study file as a TOML table:

- ``likert``: ``points`` (2 to 11) with labelled ``anchors`` (the first and last point's words, and any between);
  the answer is the point, 1 to ``points``;
- ``slider``: a number in ``[low, high]`` on a ``step`` grid (the raw NASA-TLX's 0 to 100 by 5), its two ends
  labelled by ``anchors``;
- ``choice``: one of ``options``;
- ``multiple``: some of ``options``, at least ``fewest`` and at most ``most``;
- ``number``: a number in ``[low, high]``, a whole one with ``whole = true``;
- ``text``: free text of at most ``max_length`` characters.

Every item may be ``optional`` (an unanswered optional item is stored as None). ``Question.check(answer)`` returns
the value to store or raises ``AnswerError`` naming the item and what is wrong: a number that is not finite, out
of range or off the grid, an option that is not one, text too long or with control characters, a wrong type.
"""

from __future__ import annotations

import math
import unicodedata
from dataclasses import dataclass
from typing import Any

from coplay.core.errors import ConfigError, CoplayError

KINDS = ("likert", "slider", "choice", "multiple", "number", "text")
ID_CHARS = frozenset("abcdefghijklmnopqrstuvwxyz0123456789_")
TEXT_MAX = 10_000  # characters: the most any free-text item may allow
OPTION_MAX = 200  # characters of one option or anchor


class AnswerError(CoplayError, ValueError):
    """An answer that cannot be stored: the item's id and what is wrong with it."""


@dataclass(frozen=True)
class Question:
    """One questionnaire item (see the module's docstring for the kinds and their fields)."""

    id: str
    kind: str
    prompt: str
    optional: bool = False
    points: int = 0
    anchors: tuple[str, ...] = ()
    low: float = 0.0
    high: float = 0.0
    step: float = 0.0
    whole: bool = False
    options: tuple[str, ...] = ()
    fewest: int = 0
    most: int = 0
    max_length: int = 0

    def check(self, answer: Any) -> Any:
        """The value to store for ``answer`` (what the page sent, parsed from JSON), or ``AnswerError``."""
        if answer is None:
            if self.optional:
                return None
            raise AnswerError(f"{self.id}: an answer is required")
        check = getattr(self, f"_check_{self.kind}")
        return check(answer)

    def _number(self, answer: Any) -> float:
        if isinstance(answer, bool) or not isinstance(answer, (int, float)):
            raise AnswerError(f"{self.id}: a number is required, got {type(answer).__name__}")
        value = float(answer)
        if not math.isfinite(value):
            raise AnswerError(f"{self.id}: {answer!r} is not a finite number")
        if not self.low <= value <= self.high:
            raise AnswerError(f"{self.id}: {value:g} is outside [{self.low:g}, {self.high:g}]")
        return value

    def _check_likert(self, answer: Any) -> int:
        value = self._whole(answer)
        if not 1 <= value <= self.points:
            raise AnswerError(f"{self.id}: a point from 1 to {self.points} is required, got {value}")
        return value

    def _whole(self, answer: Any) -> int:
        if isinstance(answer, bool) or not isinstance(answer, int):
            if isinstance(answer, float) and math.isfinite(answer) and answer.is_integer():
                return int(answer)
            raise AnswerError(f"{self.id}: a whole number is required, got {answer!r}")
        return answer

    def _check_slider(self, answer: Any) -> float:
        value = self._number(answer)
        steps = (value - self.low) / self.step
        if abs(steps - round(steps)) > 1e-9:
            raise AnswerError(f"{self.id}: {value:g} is not on the slider's steps of {self.step:g} from {self.low:g}")
        return self.low + round(steps) * self.step

    def _check_number(self, answer: Any) -> float | int:
        value = self._number(answer)
        if self.whole:
            if not value.is_integer():
                raise AnswerError(f"{self.id}: a whole number is required, got {value:g}")
            return int(value)
        return value

    def _check_choice(self, answer: Any) -> str:
        if not isinstance(answer, str) or answer not in self.options:
            raise AnswerError(f"{self.id}: one of {list(self.options)} is required, got {_shown(answer)}")
        return answer

    def _check_multiple(self, answer: Any) -> list[str]:
        if not isinstance(answer, list) or not all(isinstance(a, str) for a in answer):
            raise AnswerError(f"{self.id}: a list of options is required, got {_shown(answer)}")
        unknown = [a for a in answer if a not in self.options]
        if unknown:
            raise AnswerError(f"{self.id}: {_shown(unknown)} are not among {list(self.options)}")
        if len(set(answer)) != len(answer):
            raise AnswerError(f"{self.id}: an option is given twice")
        if not self.fewest <= len(answer) <= self.most:
            raise AnswerError(
                f"{self.id}: between {self.fewest} and {self.most} options are required, got {len(answer)}"
            )
        return [o for o in self.options if o in answer]  # in the item's order, whatever order the page sent

    def _check_text(self, answer: Any) -> str:
        if not isinstance(answer, str):
            raise AnswerError(f"{self.id}: text is required, got {type(answer).__name__}")
        if len(answer) > self.max_length:
            raise AnswerError(f"{self.id}: at most {self.max_length} characters, got {len(answer)}")
        if any(unicodedata.category(c) in ("Cc", "Cs") and c not in "\n\t" for c in answer):
            raise AnswerError(f"{self.id}: control characters are not text")
        if not self.optional and not answer.strip():
            raise AnswerError(f"{self.id}: an answer is required")
        return answer


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# -- reading items from a study file -----------------------------------------------------------------------------------

_FIELDS = {
    "likert": {"points", "anchors"},
    "slider": {"low", "high", "step", "anchors"},
    "choice": {"options"},
    "multiple": {"options", "fewest", "most"},
    "number": {"low", "high", "whole"},
    "text": {"max_length"},
}
_COMMON = {"id", "kind", "prompt", "optional"}


def question_from(data: Any, where: str) -> Question:
    """The item a study file's table ``data`` describes; ``ConfigError`` naming ``where`` and what is wrong."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: an item is a table (id, kind, prompt, ...), got {_shown(data)}")
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{where}: kind must be one of {list(KINDS)}, got {_shown(kind)}")
    allowed = _COMMON | _FIELDS[kind]
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; a {kind} item takes {sorted(allowed)}")
    qid = data.get("id")
    if not isinstance(qid, str) or not 1 <= len(qid) <= 64 or not set(qid) <= ID_CHARS:
        raise ConfigError(f"{where}: id must be 1 to 64 lower-case letters, digits or '_', got {_shown(qid)}")
    prompt = data.get("prompt")
    if not isinstance(prompt, str) or not prompt.strip() or len(prompt) > TEXT_MAX:
        raise ConfigError(f"{where} ({qid}): prompt must be text")
    optional = data.get("optional", False)
    if not isinstance(optional, bool):
        raise ConfigError(f"{where} ({qid}): optional must be true or false")
    values: dict[str, Any] = {"id": qid, "kind": kind, "prompt": prompt, "optional": optional}
    here = f"{where} ({qid})"
    if kind == "likert":
        values["points"] = _int(data, "points", here, 2, 11)
        anchors = _labels(data, "anchors", here)
        if not 2 <= len(anchors) <= values["points"]:
            raise ConfigError(f"{here}: anchors label the first and last point (and any between): 2 to "
                              f"{values['points']} labels, got {len(anchors)}")  # fmt: skip
        values["anchors"] = anchors
    elif kind in ("slider", "number"):
        low, high = _float(data, "low", here), _float(data, "high", here)
        if not low < high:
            raise ConfigError(f"{here}: low must be below high, got [{low:g}, {high:g}]")
        values.update(low=low, high=high)
        if kind == "slider":
            anchors = _labels(data, "anchors", here)
            if len(anchors) != 2:
                raise ConfigError(f"{here}: a slider's anchors are the words at its two ends: 2 labels")
            values["anchors"] = anchors
            step = _float(data, "step", here)
            if not 0 < step <= high - low or abs((high - low) / step - round((high - low) / step)) > 1e-9:
                raise ConfigError(f"{here}: step must divide [{low:g}, {high:g}] evenly, got {step:g}")
            values["step"] = step
        else:
            whole = data.get("whole", False)
            if not isinstance(whole, bool):
                raise ConfigError(f"{here}: whole must be true or false")
            values["whole"] = whole
    elif kind in ("choice", "multiple"):
        options = _labels(data, "options", here)
        if len(options) < 2 or len(set(options)) != len(options):
            raise ConfigError(f"{here}: options must be two or more different labels")
        values["options"] = options
        if kind == "multiple":
            values["fewest"] = _int(data, "fewest", here, 0, len(options), default=0)
            values["most"] = _int(data, "most", here, max(values["fewest"], 1), len(options), default=len(options))
    else:
        values["max_length"] = _int(data, "max_length", here, 1, TEXT_MAX, default=1000)
    return Question(**values)


def _int(data: dict[str, Any], key: str, where: str, low: int, high: int, default: int | None = None) -> int:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{where}: {key} must be a whole number in [{low}, {high}], got {_shown(value)}")
    return value


def _float(data: dict[str, Any], key: str, where: str) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: {key} must be a finite number, got {_shown(value)}")
    return float(value)


def _labels(data: dict[str, Any], key: str, where: str) -> tuple[str, ...]:
    value = data.get(key)
    if not isinstance(value, list) or not all(isinstance(v, str) and 0 < len(v.strip()) <= OPTION_MAX for v in value):
        raise ConfigError(f"{where}: {key} must be a list of labels (1 to {OPTION_MAX} characters each)")
    return tuple(value)


def form_answer(question: Question, values: list[str]) -> Any:
    """What an HTML form sent for ``question`` (each of its fields' string values) as ``Question.check`` takes it:
    a number from a Likert point, slider or number field, the option chosen, the options ticked, the text. An empty
    field is no answer (None); a field given twice where one is wanted, or a number that does not parse, is
    ``AnswerError``."""
    if question.kind == "multiple":
        return list(values) if values else None
    if len(values) > 1:
        raise AnswerError(f"{question.id}: one answer is wanted, got {len(values)}")
    value = values[0] if values else ""
    if question.kind == "text":
        return value if value.strip() or not question.optional else None
    if not value.strip():
        return None
    if question.kind == "choice":
        return value
    try:
        number = float(value)
    except ValueError:
        raise AnswerError(f"{question.id}: {_shown(value)} is not a number") from None
    return int(number) if question.kind == "likert" and number.is_integer() else number
