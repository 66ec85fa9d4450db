"""Ground truth exchange formats: CSV and ELAN .eaf.

CSV: ``id,layer,label,object,start_frame,end_frame,tolerance_frames`` (one
row per label; ``object`` and ``tolerance_frames`` may be empty).

ELAN (EAF 3.0): one tier per layer (``primitive``, ``task``, ``action``),
time slots in milliseconds. A label's frames ``[start, end]`` (inclusive)
become the media interval ``[start/fps, (end+1)/fps)``, which is what ELAN
shows for a segment covering those frames; a primitive's object is written
into the value as ``label(object)``. Reading converts back with the same
rule, so a round trip keeps every frame (for fps below 1000).
"""

from __future__ import annotations

import csv
import io
import re
import uuid
import xml.etree.ElementTree as ET
from datetime import datetime, timezone

from core.formats import LAYERS, Annotations, Label

from .store import BadUpload

CSV_COLUMNS = ("id", "layer", "label", "object", "start_frame", "end_frame", "tolerance_frames")
_VALUE_RE = re.compile(r"^(?P<label>[^()]+)\((?P<object>[^()]+)\)$")
_ID_PREFIX = "actrec-"


def annotations_to_csv(ann: Annotations) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for lab in sorted(ann.labels, key=lambda l: (LAYERS.index(l.layer), l.start_frame, l.end_frame)):
        w.writerow([lab.id, lab.layer, lab.label, lab.object or "", lab.start_frame, lab.end_frame, "" if lab.tolerance_frames is None else lab.tolerance_frames])
    return out.getvalue()


def labels_from_csv(text: str, shown: str = "CSV") -> list[dict]:
    """Parse the CSV form; raises :class:`BadUpload` naming the line and column."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise BadUpload(f"{shown}: the file is empty; expected the header {','.join(CSV_COLUMNS)}") from None
    required = {"layer", "label", "start_frame", "end_frame"}
    if not required <= set(header):
        raise BadUpload(f"{shown}: header must name at least {', '.join(sorted(required))} (columns: {','.join(CSV_COLUMNS)}); got {','.join(header)}")
    unknown = set(header) - set(CSV_COLUMNS)
    if unknown:
        raise BadUpload(f"{shown}: unknown column(s) {', '.join(sorted(unknown))}")
    labels = []
    for row in reader:
        line = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise BadUpload(f"{shown} line {line}: expected {len(header)} fields, got {len(row)}")
        rec = {k: v.strip() for k, v in zip(header, row)}
        lab: dict = {"id": rec.get("id") or uuid.uuid4().hex, "layer": rec["layer"], "label": rec["label"]}
        if rec.get("object"):
            lab["object"] = rec["object"]
        for col in ("start_frame", "end_frame", "tolerance_frames"):
            val = rec.get(col, "")
            if val == "":
                if col == "tolerance_frames":
                    continue
                raise BadUpload(f"{shown} line {line}, column {col}: value is missing")
            try:
                lab[col] = int(val)
            except ValueError:
                raise BadUpload(f"{shown} line {line}, column {col}: {val!r} is not an integer frame") from None
        labels.append(lab)
    return labels


def annotations_to_eaf(ann: Annotations, fps: float, media_url: str | None = None) -> str:
    """ELAN Annotation Format 3.0: tiers per layer, time slots in ms."""
    root = ET.Element(
        "ANNOTATION_DOCUMENT",
        {
            "AUTHOR": "actrec",
            "DATE": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "FORMAT": "3.0",
            "VERSION": "3.0",
            "xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
            "xsi:noNamespaceSchemaLocation": "http://www.mpi.nl/tools/elan/EAFv3.0.xsd",
        },
    )
    header = ET.SubElement(root, "HEADER", {"MEDIA_FILE": "", "TIME_UNITS": "milliseconds"})
    if media_url:
        ET.SubElement(header, "MEDIA_DESCRIPTOR", {"MEDIA_URL": media_url, "MIME_TYPE": "video/*"})
    prop = ET.SubElement(header, "PROPERTY", {"NAME": "actrec:sequence"})
    prop.text = ann.sequence
    prop = ET.SubElement(header, "PROPERTY", {"NAME": "actrec:fps"})
    prop.text = repr(float(fps))
    order = ET.SubElement(root, "TIME_ORDER")
    slots: dict[int, str] = {}

    def slot(ms: int) -> str:
        if ms not in slots:
            slots[ms] = f"ts{len(slots) + 1}"
        return slots[ms]

    tiers = []
    for layer in LAYERS:
        labs = ann.layer(layer)
        if not labs:
            continue
        tier = ET.Element("TIER", {"TIER_ID": layer, "LINGUISTIC_TYPE_REF": "default-lt"})
        for lab in labs:
            t1 = slot(frame_to_ms(lab.start_frame, fps))
            t2 = slot(frame_to_ms(lab.end_frame + 1, fps))
            a = ET.SubElement(tier, "ANNOTATION")
            aa = ET.SubElement(a, "ALIGNABLE_ANNOTATION", {"ANNOTATION_ID": _ID_PREFIX + lab.id, "TIME_SLOT_REF1": t1, "TIME_SLOT_REF2": t2})
            val = ET.SubElement(aa, "ANNOTATION_VALUE")
            val.text = lab.label if lab.object is None else f"{lab.label}({lab.object})"
        tiers.append(tier)
    for ms, sid in sorted(slots.items()):
        ET.SubElement(order, "TIME_SLOT", {"TIME_SLOT_ID": sid, "TIME_VALUE": str(ms)})
    root.extend(tiers)
    ET.SubElement(root, "LINGUISTIC_TYPE", {"LINGUISTIC_TYPE_ID": "default-lt", "TIME_ALIGNABLE": "true", "GRAPHIC_REFERENCES": "false"})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def frame_to_ms(frame: int, fps: float) -> int:
    return int(round(frame * 1000.0 / fps))


def ms_to_frame(ms: float, fps: float) -> int:
    return int(round(ms * fps / 1000.0))


def labels_from_eaf(text: str, fps: float, shown: str = "EAF") -> list[dict]:
    """Read the tiers named after layers (others are ignored, and named in the error if none match)."""
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise BadUpload(f"{shown}: document type declarations are not accepted")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise BadUpload(f"{shown}: not well-formed XML ({e})") from None
    if root.tag != "ANNOTATION_DOCUMENT":
        raise BadUpload(f"{shown}: the root element is <{root.tag}>, expected <ANNOTATION_DOCUMENT> (ELAN .eaf)")
    header = root.find("HEADER")
    units = header.get("TIME_UNITS", "milliseconds") if header is not None else "milliseconds"
    if units != "milliseconds":
        raise BadUpload(f"{shown}: TIME_UNITS is {units!r}; only milliseconds are supported")
    slots: dict[str, int] = {}
    for ts in root.iterfind("TIME_ORDER/TIME_SLOT"):
        sid, val = ts.get("TIME_SLOT_ID"), ts.get("TIME_VALUE")
        if sid and val is not None:
            try:
                slots[sid] = int(val)
            except ValueError:
                raise BadUpload(f"{shown}: time slot {sid!r} has value {val!r}, not milliseconds") from None
    labels = []
    tier_names = []
    for tier in root.iterfind("TIER"):
        layer = tier.get("TIER_ID", "")
        tier_names.append(layer)
        if layer not in LAYERS:
            continue
        for aa in tier.iterfind("ANNOTATION/ALIGNABLE_ANNOTATION"):
            aid = aa.get("ANNOTATION_ID", "")
            r1, r2 = aa.get("TIME_SLOT_REF1"), aa.get("TIME_SLOT_REF2")
            if r1 not in slots or r2 not in slots:
                raise BadUpload(f"{shown}: annotation {aid!r} in tier {layer!r} refers to a time slot without a time value")
            value = (aa.findtext("ANNOTATION_VALUE") or "").strip()
            if not value:
                raise BadUpload(f"{shown}: annotation {aid!r} in tier {layer!r} has an empty value")
            lab: dict = {"id": aid[len(_ID_PREFIX):] if aid.startswith(_ID_PREFIX) else uuid.uuid4().hex, "layer": layer}
            m = _VALUE_RE.match(value)
            if m:
                lab["label"], lab["object"] = m["label"].strip(), m["object"].strip()
            elif layer == "primitive" and " " in value:
                lab["label"], lab["object"] = value.split(None, 1)
            else:
                lab["label"] = value
            start = ms_to_frame(slots[r1], fps)
            end = max(start, ms_to_frame(slots[r2], fps) - 1)
            lab["start_frame"], lab["end_frame"] = start, end
            labels.append(lab)
    if not labels and not any(t in LAYERS for t in tier_names):
        raise BadUpload(f"{shown}: no tier named primitive, task or action (tiers: {', '.join(tier_names) or 'none'})")
    return labels
