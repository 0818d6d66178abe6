"""The JSON schema of ``run.json`` (``lfdbench-run-1``), checked by :func:`lfdbench.records.read_run_record`.

It types every field a reader of a record relies on (the report, a rerun's reuse
check, ``scripts/``) and leaves free-form only what nothing reads by structure
(``config``, ``environment``, ``details``, a method's ``fit_info`` and ``choices``).
Records written before artefacts were listed (no ``record_format``) are valid:
``artefacts`` is required only from ``record_format`` 2 on.
"""

from __future__ import annotations

#: the largest finite double: a metric beyond it (JSON allows 1e400) is no number a table can show
_MAX = 1.7976931348623157e308
FINITE = {"type": "number", "minimum": -_MAX, "maximum": _MAX}
SHORT_TEXT = {"type": "string", "maxLength": 1000}
TEXT = {"type": "string", "maxLength": 200_000}
SCALAR = {"anyOf": [{"type": ["string", "boolean", "null"]}, FINITE]}
OPT_TEXT = {"anyOf": [TEXT, {"type": "null"}]}
OPT_SHORT = {"anyOf": [SHORT_TEXT, {"type": "null"}]}
METRIC_VALUE = {"anyOf": [FINITE, SHORT_TEXT, {"type": "null"}]}
NAME = {"type": "string", "minLength": 1, "maxLength": 200}
#: a path inside the job folder: relative, no "..", no control characters
REL_PATH = r"^(?!/)(?!.*(^|/)\.\.(/|$))[^\x00-\x1f\x7f\\]{1,500}$"

METRIC_SPEC = {
    "type": "object",
    "required": ["name"],
    "properties": {
        "name": NAME, "unit": OPT_SHORT, "display": OPT_SHORT, "direction": OPT_SHORT,
        "digits": OPT_SHORT, "description": OPT_TEXT, "headline": {"type": ["boolean", "null"]},
        "plot": {"type": ["boolean", "null"]},
        "scale": {"anyOf": [FINITE, {"type": "null"}]},
    },
}

RUN_RECORD_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://lfdbench/run-record/lfdbench-run-1.json",
    "title": "lfdbench run record (run.json)",
    "type": "object",
    "required": ["schema", "job_id", "status", "method", "task", "metrics", "complete"],
    "properties": {
        "schema": {"const": "lfdbench-run-1"},
        "record_format": {"type": "integer", "minimum": 1},
        "job_id": {"type": "string", "pattern": r"^[A-Za-z0-9_.-]{1,300}$"},
        "job_hash": {"type": "string", "pattern": r"^[0-9a-f]{6,64}$"},
        "status": {"enum": ["ok", "failed", "skipped"]},
        "failure_kind": OPT_SHORT,
        "error": OPT_TEXT,
        "traceback": OPT_TEXT,
        "exit_code": {"anyOf": [{"type": "integer", "minimum": 0, "maximum": 255},
                                {"type": "null"}]},
        "complete": {"const": True},
        "config": {"type": "object"},
        "seed": SCALAR,
        "method": {
            "type": "object",
            "required": ["name"],
            "properties": {
                "name": {"anyOf": [NAME, {"type": "null"}]},
                "params": {"type": "object"},
                "display_name": OPT_SHORT,
                "order": {"anyOf": [FINITE, {"type": "null"}]},
                "version": {"anyOf": [SHORT_TEXT, FINITE, {"type": "null"}]},
                "reference": OPT_TEXT,
                "source": OPT_TEXT,
                "time_indexed": {"type": "boolean"},
                "fit_info": {"type": "object"},
                "choices": {"type": ["object", "null"]},
            },
        },
        "task": {
            "type": "object",
            "required": ["name"],
            "properties": {
                "name": {"anyOf": [NAME, {"type": "null"}]},
                "id": {"anyOf": [NAME, {"type": "null"}]},
                "params": {"type": "object"},
                "version": {"anyOf": [SHORT_TEXT, FINITE, {"type": "null"}]},
                "n_dims": {"type": ["integer", "null"], "minimum": 0},
                "display_name": OPT_SHORT,
                "table_note": OPT_TEXT,
                "source": OPT_TEXT,
                "fingerprint": {"type": ["object", "null"]},
                "protocol": {"type": ["object", "null"]},
                "metrics": {"type": "array", "items": METRIC_SPEC},
                "reference": {"anyOf": [{"type": "null"}, {
                    "type": "object", "properties": {"columns": {"type": "object"},
                                                     "source": OPT_TEXT}}]},
            },
        },
        "metrics": {"type": "object", "propertyNames": {"maxLength": 200},
                    "additionalProperties": METRIC_VALUE},
        "metric_notes": {"type": "object", "additionalProperties": OPT_TEXT},
        "timings": {"type": "object", "additionalProperties": {
            "anyOf": [FINITE, {"type": "null"},
                      {"type": "object", "additionalProperties": {"anyOf": [FINITE,
                                                                            {"type": "null"}]}}]}},
        "certificate": {"anyOf": [{"type": "null"}, {
            "type": "object", "additionalProperties": {"type": ["boolean", "null"]}}]},
        "integrator": {"type": "object"},
        "details": {"type": ["object", "null"]},
        "environment": {"type": "object"},
        "figures": {"anyOf": [{"type": "null"},
                              {"type": "array", "items": {"type": "string", "pattern": REL_PATH}}]},
        "figures_error": OPT_TEXT,
        "started": OPT_SHORT,
        "finished": OPT_SHORT,
        "upgraded": {"type": "object"},
        "artefacts": {
            "type": "object",
            "propertyNames": {"pattern": REL_PATH},
            "additionalProperties": {
                "type": "object", "required": ["size", "sha256"], "additionalProperties": False,
                "properties": {"size": {"type": "integer", "minimum": 0},
                               "sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$"}}},
        },
    },
    # from record_format 2 on, every file the job wrote beside run.json is listed
    "if": {"required": ["record_format"], "properties": {"record_format": {"minimum": 2}}},
    "then": {"required": ["artefacts"]},
}
