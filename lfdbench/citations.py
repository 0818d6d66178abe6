"""References: the BibTeX a plugin declares, what a run records, what a sweep must cite.

A plugin declares its references as a class attribute ``citations``, a tuple of
BibTeX entries (strings), and a task also its data's licence (``data_licence``).
The runner records each plugin's entries, with their keys, under ``method`` and
``task`` in ``run.json`` (:func:`plugin_citations`); ``lfdbench cite DIR``
(:func:`cite_folder`) prints the BibTeX of everything a folder's runs used,
the harness itself (:data:`LFDBENCH_BIBTEX`, matching ``CITATION.cff``) first,
de-duplicated by key; the report ends every Table 1 page with the same entries'
keys and titles (:func:`references_section`).

Records made before plugins declared references carry no ``citations``: for
them ``cite`` falls back to the installed plugin classes by name and says so.

The parser here is deliberately small and strict (entries ``@type{key, field =
{value} | "value" | number, ...}`` with balanced braces); the test suite checks
its output with a full BibTeX parser.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ContractError

#: how the harness itself is cited (keep in step with CITATION.cff at the repo root)
LFDBENCH_KEY = "lfdbench2026"
LFDBENCH_BIBTEX = """@misc{lfdbench2026,
  author       = {{the lfdbench developers}},
  title        = {lfdbench: a benchmark harness for learning stable vector fields from demonstrations},
  year         = {2026},
  note         = {Version 0.1.0. Software, MIT licence}
}"""

_KEY_RE = re.compile(r"[A-Za-z0-9_:.\-+/]+")
_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")


@dataclass
class BibEntry:
    """One parsed BibTeX entry: its type, key, fields (lower-case names) and text."""

    type: str
    key: str
    fields: dict = field(default_factory=dict)
    text: str = ""

    @property
    def title(self) -> str:
        return strip_braces(self.fields.get("title", ""))

    @property
    def year(self) -> str:
        return strip_braces(self.fields.get("year", ""))

    @property
    def first_author(self) -> str:
        """The first author's family name (``"Khansari-Zadeh"``), or the editor's, or ""."""
        names = self.fields.get("author") or self.fields.get("editor") or ""
        first = re.split(r"\s+and\s+", names.strip(), maxsplit=1)[0].strip()
        if first.startswith("{") and first.endswith("}"):  # a corporate name: {the X developers}
            return strip_braces(first)
        first = strip_braces(first)
        if "," in first:
            return first.split(",")[0].strip()
        return first.split()[-1] if first.split() else ""

    def short(self) -> str:
        """``"Khansari-Zadeh 2011"``; ``et al.`` where there are more than two authors."""
        names = self.fields.get("author") or ""
        n = len(re.split(r"\s+and\s+", names.strip())) if names.strip() else 0
        who = self.first_author + (" et al." if n > 2 else "")
        return " ".join(p for p in (who, self.year) if p) or self.key


def strip_braces(text: str) -> str:
    """A field value as plain text: braces dropped, white space collapsed."""
    return " ".join(str(text).replace("{", "").replace("}", "").split())


def parse_bibtex(text: str) -> list[BibEntry]:
    """Every entry in ``text``; raise :class:`ContractError` on anything malformed.

    Text outside entries is ignored (as BibTeX does); ``@comment``, ``@string``
    and ``@preamble`` are not accepted in a plugin's declaration.
    """
    entries, pos, n = [], 0, len(text)
    while True:
        at = text.find("@", pos)
        if at < 0:
            return entries
        m = _NAME_RE.match(text, at + 1)
        if not m:
            raise ContractError(f"BibTeX: '@' not followed by an entry type near {text[at:at + 30]!r}")
        etype = m.group(0).lower()
        if etype in ("comment", "string", "preamble"):
            raise ContractError(f"BibTeX: @{etype} is not supported in a declared entry")
        i = _skip_ws(text, m.end())
        if i >= n or text[i] not in "{(":
            raise ContractError(f"BibTeX: @{etype} has no opening brace")
        close = "}" if text[i] == "{" else ")"
        i = _skip_ws(text, i + 1)
        km = _KEY_RE.match(text, i)
        if not km:
            raise ContractError(f"BibTeX: @{etype} entry has no key")
        key = km.group(0)
        i = _skip_ws(text, km.end())
        fields: dict[str, str] = {}
        while True:
            if i >= n:
                raise ContractError(f"BibTeX: entry {key!r} is not closed")
            if text[i] == close:
                i += 1
                break
            if text[i] != ",":
                raise ContractError(f"BibTeX: entry {key!r}: expected ',' or the closing brace "
                                    f"near {text[i:i + 30]!r}")
            i = _skip_ws(text, i + 1)
            if i < n and text[i] == close:  # trailing comma
                i += 1
                break
            fm = _NAME_RE.match(text, i)
            if not fm:
                raise ContractError(f"BibTeX: entry {key!r}: expected a field name near "
                                    f"{text[i:i + 30]!r}")
            name = fm.group(0).lower()
            i = _skip_ws(text, fm.end())
            if i >= n or text[i] != "=":
                raise ContractError(f"BibTeX: entry {key!r}: field {name!r} has no '='")
            i = _skip_ws(text, i + 1)
            value, i = _value(text, i, key, name)
            if name in fields:
                raise ContractError(f"BibTeX: entry {key!r}: field {name!r} given twice")
            fields[name] = value
            i = _skip_ws(text, i)
        entries.append(BibEntry(etype, key, fields, text[at:i].strip()))
        pos = i


def _skip_ws(text: str, i: int) -> int:
    while i < len(text) and text[i].isspace():
        i += 1
    return i


def _value(text: str, i: int, key: str, name: str) -> tuple[str, int]:
    """One field value (``{...}``, ``"..."`` or a bare number), joined by ``#`` if concatenated."""
    parts = []
    while True:
        if i < len(text) and text[i] == "{":
            depth, j = 0, i
            while j < len(text):
                if text[j] == "{":
                    depth += 1
                elif text[j] == "}":
                    depth -= 1
                    if depth == 0:
                        break
                j += 1
            if depth:
                raise ContractError(f"BibTeX: entry {key!r}: unbalanced braces in {name!r}")
            parts.append(text[i + 1:j])
            i = j + 1
        elif i < len(text) and text[i] == '"':
            j, depth = i + 1, 0
            while j < len(text) and not (text[j] == '"' and depth == 0):
                depth += {"{": 1, "}": -1}.get(text[j], 0)
                j += 1
            if j >= len(text) or depth:
                raise ContractError(f"BibTeX: entry {key!r}: unterminated value of {name!r}")
            parts.append(text[i + 1:j])
            i = j + 1
        else:
            m = re.compile(r"\d+").match(text, i)
            if not m:
                raise ContractError(f"BibTeX: entry {key!r}: field {name!r} needs a value in "
                                    "braces, quotes or digits (macros are not supported)")
            parts.append(m.group(0))
            i = m.end()
        j = _skip_ws(text, i)
        if j < len(text) and text[j] == "#":
            i = _skip_ws(text, j + 1)
            continue
        return "".join(parts), i


def check_entry(entry: BibEntry) -> list[str]:
    """What a declared entry lacks: a title, a year, an author (or editor or organisation)."""
    problems = []
    if not entry.title:
        problems.append("no title")
    if not entry.year:
        problems.append("no year")
    if not any(entry.fields.get(f) for f in ("author", "editor", "organization")):
        problems.append("no author")
    return [f"entry {entry.key!r}: {p}" for p in problems]


def plugin_citations(cls) -> list[dict]:
    """A plugin class's declared references as recorded: ``[{"key", "bibtex"}, ...]``.

    Never raises: a declaration that does not parse is recorded with
    ``key: None`` and its ``error`` (``lfdbench check-method`` / ``check-task`` fail it).
    """
    declared = getattr(cls, "citations", ()) or ()
    if isinstance(declared, str):
        declared = (declared,)
    out = []
    for text in declared:
        try:
            entries = parse_bibtex(str(text))
            if len(entries) != 1:
                raise ContractError(f"each item of citations must hold one BibTeX entry, "
                                    f"found {len(entries)}")
            out.append({"key": entries[0].key, "bibtex": entries[0].text})
        except ContractError as exc:
            out.append({"key": None, "bibtex": str(text), "error": str(exc)})
    return out


def citation_problems(cls) -> list[str]:
    """Everything wrong with a plugin's ``citations`` (empty when they are valid)."""
    declared = getattr(cls, "citations", ())
    if isinstance(declared, str) or not isinstance(declared, (tuple, list)):
        return [f"citations must be a tuple of BibTeX entries (strings), got {type(declared).__name__}"]
    problems, keys = [], set()
    for item in plugin_citations(cls):
        if item.get("error"):
            problems.append(item["error"])
            continue
        entry = parse_bibtex(item["bibtex"])[0]
        problems += check_entry(entry)
        if entry.key in keys:
            problems.append(f"key {entry.key!r} declared twice")
        keys.add(entry.key)
    licence = getattr(cls, "data_licence", "")
    if not isinstance(licence, str):
        problems.append(f"data_licence must be a string, got {type(licence).__name__}")
    return problems


def short_reference(cls) -> str:
    """``"El Khadir 2019; Khansari-Zadeh 2011"``: first author and year of each declared entry."""
    shorts = []
    for item in plugin_citations(cls):
        if item.get("error"):
            shorts.append("(invalid BibTeX)")
        else:
            shorts.append(parse_bibtex(item["bibtex"])[0].short())
    return "; ".join(shorts)


# -- what a folder's runs used --------------------------------------------------------------
@dataclass
class _Used:
    """The references collected from run records, in order of first use."""

    entries: dict = field(default_factory=dict)  # key -> BibEntry
    users: dict = field(default_factory=dict)  # key -> ["task lasa", "method seds", ...]
    comments: list = field(default_factory=list)
    fallback: list = field(default_factory=list)  # "method x" whose entries came from the class
    licences: dict = field(default_factory=dict)  # "task x" -> its data_licence

    def add(self, item: dict, user: str):
        if item.get("error") or not item.get("key"):
            self.comments.append(f"% {user}: a declared entry is not valid BibTeX "
                                 f"({item.get('error', 'no key')}); left out")
            return
        try:
            entry = parse_bibtex(item["bibtex"])[0]
        except (ContractError, IndexError) as exc:
            self.comments.append(f"% {user}: recorded entry {item.get('key')!r} is not valid "
                                 f"BibTeX ({exc}); left out")
            return
        if entry.key in self.entries:
            if _normalised(self.entries[entry.key].text) != _normalised(entry.text):
                note = (f"% key {entry.key}: {user} declares a different entry than "
                        f"{self.users[entry.key][0]}; the first one is kept")
                if note not in self.comments:
                    self.comments.append(note)
        else:
            self.entries[entry.key] = entry
            self.users[entry.key] = []
        if user not in self.users[entry.key]:
            self.users[entry.key].append(user)


def _normalised(text: str) -> str:
    return " ".join(text.split())


def _installed_citations(kind: str, name: str):
    """The installed plugin class's entries, or None (and why) if it cannot be loaded."""
    from . import registry

    try:
        return plugin_citations(registry.get_class(kind, name)), None
    except Exception as exc:  # unknown or broken plugin
        return None, str(exc)


def used_references(records: list[dict], *, fallback: bool = True) -> _Used:
    """The references of every method and task the records used (harness first)."""
    used = _Used()
    used.add({"key": LFDBENCH_KEY, "bibtex": LFDBENCH_BIBTEX}, "lfdbench")
    plugins: dict[tuple[str, str], object] = {}
    for kind in ("task", "method"):  # tasks first: the seed paper and the data sets lead
        for rec in records:
            part = rec.get(kind) or {}
            name = str(part.get("name"))
            if (kind, name) in plugins and plugins[(kind, name)] is not None:
                continue
            plugins[(kind, name)] = part.get("citations")
            if kind == "task" and part.get("data_licence"):
                used.licences[f"task {name}"] = part["data_licence"]
    for (kind, name), recorded in plugins.items():
        user = f"{kind} {name}"
        if recorded is None:
            if not fallback:
                continue
            recorded, why = _installed_citations(kind, name)
            if recorded is None:
                used.comments.append(f"% {user}: its records carry no citations and the plugin "
                                     f"is not installed ({why}); its references are unknown")
                continue
            used.fallback.append(user)
            if kind == "task" and user not in used.licences:
                try:
                    from . import registry

                    used.licences[user] = registry.get_class(kind, name).data_licence or ""
                except Exception:
                    pass
        if not recorded:
            used.comments.append(f"% no reference declared by {user}")
            continue
        for item in recorded:
            used.add(item, user)
    return used


def _read_records(folder) -> tuple[list[dict], list[str]]:
    from .records import CorruptRecordError, read_run_record

    records, problems = [], []
    for path in sorted(Path(folder).rglob("run.json")):
        try:
            records.append(read_run_record(path))
        except CorruptRecordError as exc:
            problems.append(str(exc))
    return records, problems


def cite_folder(folder) -> str:
    """The BibTeX of everything the run records under ``folder`` used (``lfdbench cite``)."""
    folder = Path(folder)
    records, problems = _read_records(folder)
    used = used_references(records)
    lines = [f"% References of the {len(records)} run record(s) under {folder}, written by "
             "`lfdbench cite`:",
             "% the harness, then each task (its protocol's paper, its data) and each method, "
             "de-duplicated by key."]
    if used.fallback:
        lines.append("% Records written before plugins declared references carry no citations; "
                     "for " + ", ".join(used.fallback) + " the entries below come from the "
                     "installed plugin classes of that name, not from the records.")
    lines += [f"% corrupt record skipped: {p}" for p in problems]
    lines += used.comments
    lines += [f"% data licence of {user}: {text}" for user, text in used.licences.items() if text]
    for key, entry in used.entries.items():
        lines += ["", f"% used by: {', '.join(used.users[key])}", entry.text]
    return "\n".join(lines) + "\n"


def references_section(records: list[dict]) -> str:
    """A page's "References" list (key, first author and year, title), from the records alone.

    Empty when no record carries citations (records made before references were
    declared): a page is rebuilt from its records, never from installed plugins.
    """
    if not any("citations" in (r.get(kind) or {}) for r in records for kind in ("method", "task")):
        return ""
    used = used_references(records, fallback=False)
    lines = ["", "## References", "",
             "BibTeX of all of these: `lfdbench cite` on this folder.", ""]
    for key, entry in used.entries.items():
        lines.append(f"- `{key}`: {entry.short()}, {entry.title} (used by "
                     f"{', '.join(used.users[key])})")
    lines += [f"- {c.lstrip('% ')}" for c in used.comments]
    return "\n".join(lines) + "\n"
