"""`awac zoo`: the shipped model zoo (husformer.zoo): list, show, check."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from awac.cli import add_command

DESCRIPTION = """\
The models shipped inside awac (package awac_zoo), loadable by name with
husformer.load_pretrained(NAME) (APMs) or allocator.load_policy(NAME).

  awac zoo list           one line per model: name, kind, data, metrics
  awac zoo show NAME      the registry entry (files with sha256, data, metrics, licence)
  awac zoo check NAME     verify the files' sha256 and, for an APM, its golden output

--zoo DIR (or $AWAC_ZOO_DIR) reads another zoo folder of the same layout."""


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "zoo", help="list and inspect the shipped models",
                         run=run, description=DESCRIPTION)
    parser.add_argument("action", choices=("list", "show", "check"), help="what to do")
    parser.add_argument("name", nargs="?", metavar="NAME", help="a model name (show, check)")
    parser.add_argument("--zoo", type=Path, default=None, metavar="DIR",
                        help="zoo folder (default: $AWAC_ZOO_DIR, else the installed zoo)")


def _summary(values: dict[str, Any], limit: int = 4) -> str:
    plain = [f"{key}={value:.3g}" if isinstance(value, float) else f"{key}={value}"
             for key, value in values.items() if isinstance(value, (int, float, str))]
    return ",".join(plain[:limit]) or "-"


def run(args: argparse.Namespace) -> None:
    from husformer import zoo
    from mocas_tools.errors import InputError

    if args.action == "list":
        if args.name:
            raise InputError("zoo list takes no NAME")
        for entry in zoo.load_registry(args.zoo)["models"]:
            print(f"{entry['name']}\t{entry.get('kind', '?')}\t"
                  f"data: {_summary(entry.get('trained_on', {}))}\t"
                  f"metrics: {_summary(entry.get('metrics', {}))}")
        return None
    if not args.name:
        raise InputError(f"zoo {args.action} needs a model NAME "
                         f"(known: {', '.join(zoo.model_names(root=args.zoo)) or 'none'})")
    if args.action == "show":
        print(json.dumps(zoo.get_entry(args.name, args.zoo), indent=2))
        return None
    entry = zoo.get_entry(args.name, args.zoo)
    files = zoo.fetch(args.name, root=args.zoo)
    print(f"{args.name}: {len(files)} files match their sha256")
    if entry.get("kind") == "apm" and "golden" in files:
        error = zoo.check_golden(args.name, root=args.zoo)
        print(f"{args.name}: golden output reproduced (max abs difference {error:.2e})")
    return None
