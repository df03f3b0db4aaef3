"""What the labeling page's API accepts: the request bodies, and one sentence for a bad one.

FastAPI validates each body against these pydantic models (strict: ``"3"`` is not a number of
seconds and ``true`` is not a query id); :func:`validation_sentence` turns pydantic's error
list into one sentence naming the field and what it accepts, the 422 the page shows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from gapref.types import MAX_LABELER_CHARS

MAX_SECONDS = 3600.0
SQLITE_MAX_INT = 2**63 - 1

QueryId = Annotated[int, Field(ge=0, le=SQLITE_MAX_INT)]
Labeler = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=MAX_LABELER_CHARS)
]


class AnswerBody(BaseModel):
    """``POST /api/answer``: the person's answer to one query."""

    # strict: "3" is not a number of seconds and true is not a query id.
    model_config = ConfigDict(extra="forbid", strict=True)

    query_id: QueryId
    choice: Literal["left", "right", "equal", "incomparable"]
    seconds: Annotated[float, Field(ge=0.0, le=MAX_SECONDS, allow_inf_nan=False)]
    labeler: Labeler


class UndoBody(BaseModel):
    """``POST /api/undo``: reopen a query the person answered."""

    model_config = ConfigDict(extra="forbid", strict=True)

    query_id: QueryId
    labeler: Labeler


#: What each field accepts, for the one-sentence answer to a malformed request.
_ACCEPTED = {
    "query_id": "a query id (a whole number, 0 or more)",
    "choice": "left, right, equal or incomparable",
    "seconds": f"a number of seconds from 0 to {MAX_SECONDS:g}",
    "labeler": f"a name of 1 to {MAX_LABELER_CHARS} characters",
    "side": "a or b",
}
_BODY_FIELDS = {
    "/api/answer": list(AnswerBody.model_fields),
    "/api/undo": list(UndoBody.model_fields),
}


def _words(items: Sequence[str]) -> str:
    """``["a", "b", "c"]`` as "a, b and c"."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _shown(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def validation_sentence(errors: Sequence[Any], path: str) -> str:
    """Pydantic's error list for a request as one sentence naming the field and what it takes.

    Only the first error is named: one fix at a time reads better than a list of five.
    """
    fields = _BODY_FIELDS.get(path, [])
    expected = f"send a JSON object with {_words(fields)}" if fields else "see the page's calls"
    if not errors:
        return f"the request is not accepted; {expected}."
    error = errors[0]
    kind = str(error.get("type", ""))
    # loc starts with where the value came from ("body", "query", "path"); the rest is the field.
    field = ".".join(str(part) for part in tuple(error.get("loc", ()))[1:])
    if kind == "json_invalid":
        return f"the request body is not valid JSON; {expected}."
    if kind == "extra_forbidden":
        return f"{field} is not an accepted field; {expected}."
    if kind == "missing":
        if not field:
            return f"the request body is missing; {expected}."
        accepted = _ACCEPTED.get(field)
        return f"{field} is missing; use {accepted}." if accepted else f"{field} is missing."
    if not field and isinstance(error.get("input"), bytes):
        return f"the request body is not JSON (Content-Type application/json); {expected}."
    if field not in _ACCEPTED:
        # The body is not an object at all (a list, a string), or an unexpected field.
        what = f"{field} " if field else "the request body "
        return f"{what}{_shown(error.get('input'))} is not accepted; {expected}."
    return f"{field}: {_shown(error.get('input'))} is not accepted; use {_ACCEPTED[field]}."
