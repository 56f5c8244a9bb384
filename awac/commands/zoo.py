"""`awac zoo`: the shipped model zoo (mocas_tools.zoo): list, show, check, and the
developer commands that add a fit-apm model (its final model or a fold's) or a trained
allocator to it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from awac.cli import add_command

DESCRIPTION = """\
The models shipped inside awac (package awac_zoo), loadable by name with
husformer.load_pretrained(NAME) (APMs) or allocator.load_policy(NAME).

  awac zoo list                    one line per model: name, kind, data, metrics
  awac zoo show NAME               the registry entry (files with sha256, data, metrics, licence)
  awac zoo check NAME              verify the files' sha256, an APM's golden output, that a policy loads

Developers (these write into the source tree's zoo, checkpoints/zoo/awac_zoo,
unless --zoo DIR is given; checkpoints/zoo/build_zoo.sh rebuilds the shipped zoo):

  awac zoo add-apm APM_ARTIFACT --name NAME [--fold K]
                                   register a fit-apm artifact's final model (trained on
                                   every participant), or with --fold K that fold's model
                                   (one its manifest lists), trained on a simulated cohort or
                                   your own recordings
  awac zoo add-allocator ALLOCATOR_ARTIFACT --name NAME
                                   register a train-allocator artifact's policy

--zoo DIR (or $AWAC_ZOO_DIR for list/show/check) reads another zoo folder of
the same layout."""

ADD_ACTIONS = {"add-apm": "apm", "add-allocator": "allocator"}  # action -> the kind it adds


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "zoo", help="list, inspect and add zoo models",
                         run=run, description=DESCRIPTION, artifact=False, seed=False)
    parser.add_argument("action", choices=("list", "show", "check", *ADD_ACTIONS),
                        help="what to do")
    parser.add_argument("target", nargs="?", metavar="NAME|ARTIFACT",
                        help="a model name (show, check) or an artifact folder (add-apm, "
                             "add-allocator)")
    parser.add_argument("--zoo", type=Path, default=None, metavar="DIR",
                        help="zoo folder (default: $AWAC_ZOO_DIR, else the installed zoo; "
                             "for add-*: the source tree's checkpoints/zoo/awac_zoo)")
    parser.add_argument("--name", default=None, help="name of the model to add (add-*)")
    parser.add_argument("--fold", type=int, default=None, metavar="K",
                        help="add-apm: ship fold K's model instead of the final model "
                             "(default: the final model, trained on every participant)")
    parser.add_argument("--description", default="", help="description (add-*; default: "
                        "made from the artifact)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a model of the same name (add-*)")
    parser.add_argument("--licence", default=None,
                        help="the terms the model may be shared under (add-*; default: the "
                             "synthetic data's licence for an awac simulate cohort, else a note "
                             "that the terms are not stated)")


def _add(args: argparse.Namespace) -> Path:
    from mocas_tools import zoo
    from mocas_tools.errors import InputError

    if not args.target:
        raise InputError(f"zoo {args.action} needs an artifact folder")
    if not args.name:
        raise InputError(f"zoo {args.action} needs --name NAME")
    target_zoo = args.zoo if args.zoo is not None else zoo.source_zoo()
    options = {} if args.fold is None else {"fold": args.fold}
    if args.action == "add-allocator" and options:
        raise InputError("zoo add-allocator takes no --fold")
    entry = zoo.add_artifact(args.name, ADD_ACTIONS[args.action], args.target, root=target_zoo,
                             description=args.description, overwrite=args.overwrite,
                             licence=args.licence, **options)
    folder = Path(target_zoo) / entry["name"]
    print(f"{entry['name']}\t{entry['kind']}\tadded to {target_zoo}\t"
          f"metrics: {zoo.metrics_summary(entry['kind'], entry['metrics'])}")
    return folder


def run(args: argparse.Namespace) -> Path | None:
    from mocas_tools import zoo
    from mocas_tools.errors import InputError

    if args.action in ADD_ACTIONS:
        return _add(args)
    if (args.fold is not None or args.name is not None or args.overwrite or args.description
            or args.licence is not None):
        raise InputError(f"zoo {args.action}: --name, --fold, --description, --licence and "
                         "--overwrite are for add-apm and add-allocator")
    if args.action == "list":
        if args.target:
            raise InputError("zoo list takes no NAME")
        for entry in zoo.load_registry(args.zoo)["models"]:
            print(zoo.describe(entry))
        return None
    if not args.target:
        raise InputError(f"zoo {args.action} needs a model NAME "
                         f"(known: {', '.join(zoo.model_names(root=args.zoo)) or 'none'})")
    if args.action == "show":
        print(json.dumps(zoo.get_entry(args.target, args.zoo), indent=2))
        return None
    for line in zoo.check(args.target, args.zoo):
        print(line)
    return None
