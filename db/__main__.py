"""Command line tool for the station database.

    python -m db export --db PATH --field NAME --format geojson|kml|csv|gpx|png|pdf --out FILE
    python -m db ingest --db PATH [FILE]        # alarms as JSON lines (protocol Alarm fields)
    python -m db import-field --db PATH --name NAME --file F.geojson|F.kml [--country C ...]
    python -m db status --db PATH --alarm ID --set confirmed|false_alarm|cleared [--note ...]
    python -m db info --db PATH

Exit code 0 on success; non-zero with a one-line reason on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

from db.export import FORMATS, export_field
from db.imports import import_field
from db.store import AlarmIn, Store


def _export(args: argparse.Namespace) -> int:
    with Store(args.db) as store:
        bar = tqdm(total=None, unit="alarm", desc=f"export {args.format}", file=sys.stderr,
                   disable=args.quiet)

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.n = done
            bar.refresh()

        n = export_field(store, args.field, args.format, args.out, progress)
        bar.close()
    print(f"wrote {n} alarms of field {args.field!r} to {args.out}")
    return 0


def _ingest(args: argparse.Namespace) -> int:
    """One alarm per line, each committed before the next is read (a killed ingest loses
    nothing it acknowledged; re-running it skips what is already stored)."""
    src = open(args.file, encoding="utf-8") if args.file else sys.stdin
    new = old = 0
    with Store(args.db) as store:
        for lineno, line in enumerate(src, 1):
            if not line.strip():
                continue
            try:
                alarm = AlarmIn.from_message(json.loads(line))
                if store.insert_alarm(alarm):
                    new += 1
                else:
                    old += 1
            except (ValueError, json.JSONDecodeError) as exc:
                print(f"line {lineno}: {exc}", file=sys.stderr)
                return 2
            if args.ack:
                print(f"ack {alarm.id}", flush=True)
    print(f"stored {new} new alarms, {old} already present", file=sys.stderr)
    return 0


def _import_field(args: argparse.Namespace) -> int:
    text = Path(args.file).read_text(encoding="utf-8")
    fmt = "kml" if args.file.lower().endswith(".kml") else "geojson"
    with Store(args.db) as store:
        f = import_field(store, args.name, text, fmt, country=args.country, region=args.region,
                         notes=args.notes)
    print(f"field {f.name!r}: {len(f.boundary)} vertices, {len(f.no_go)} no-go zones, "
          f"EPSG {f.datum.epsg} origin E {f.datum.easting:.2f} N {f.datum.northing:.2f}")
    return 0


def _status(args: argparse.Namespace) -> int:
    with Store(args.db) as store:
        ch = store.set_status(args.alarm, args.set, t=time.time(), note=args.note,
                              author=args.author)
    print(f"alarm {ch.alarm_id}: {ch.status.value}")
    return 0


def _info(args: argparse.Namespace) -> int:
    with Store(args.db) as store:
        print(f"schema version {store.schema_version}")
        for f in store.fields():
            n = len(store.alarms(field=f.name))
            print(f"field {f.name!r} ({f.region or '-'}, {f.country or '-'}): {n} alarms")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m db", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="export a field's alarm map")
    e.add_argument("--db", required=True)
    e.add_argument("--field", required=True)
    e.add_argument("--format", required=True, choices=FORMATS)
    e.add_argument("--out", required=True)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(fn=_export)
    i = sub.add_parser("ingest", help="store alarms from JSON lines (idempotent)")
    i.add_argument("--db", required=True)
    i.add_argument("file", nargs="?")
    i.add_argument("--ack", action="store_true", help="print 'ack <id>' after each commit")
    i.set_defaults(fn=_ingest)
    f = sub.add_parser("import-field", help="create a field from a GeoJSON or KML file")
    f.add_argument("--db", required=True)
    f.add_argument("--name", required=True)
    f.add_argument("--file", required=True)
    f.add_argument("--country")
    f.add_argument("--region")
    f.add_argument("--notes", default="")
    f.set_defaults(fn=_import_field)
    s = sub.add_parser("status", help="record an alarm status change")
    s.add_argument("--db", required=True)
    s.add_argument("--alarm", required=True)
    s.add_argument("--set", required=True)
    s.add_argument("--note", default="")
    s.add_argument("--author", default="")
    s.set_defaults(fn=_status)
    n = sub.add_parser("info", help="schema version, fields and alarm counts")
    n.add_argument("--db", required=True)
    n.set_defaults(fn=_info)
    args = ap.parse_args(argv)
    try:
        return args.fn(args)
    except (ValueError, KeyError, OSError, RuntimeError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
