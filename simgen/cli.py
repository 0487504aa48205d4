"""Command line: ``simgen generate | preview | info | verify | export | recipe show``."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from simgen.config import ConfigError


def _generate(args) -> int:
    from simgen.generate import generate_dataset
    from simgen.recipe import load_recipe, validate_recipe

    recipe = load_recipe(args.scene)
    if args.depth_model:
        recipe = validate_recipe(
            dataclasses.replace(recipe, sensor=dataclasses.replace(recipe.sensor, depth_model=args.depth_model)),
            "--depth-model",
        )
    summary = generate_dataset(
        recipe, args.out, args.num_scenes, args.seed, workers=args.workers, resume=args.resume, cache_dir=args.cache_dir,
        command=["simgen", *args.argv], backend=args.backend, address=args.address,
    )
    print(summary.text())
    if args.previews:
        from simgen.dataset.layout import preview_path
        from simgen.dataset.observation_reader import ObservationReader
        from simgen.preview import draw_scene_preview

        reader = ObservationReader(args.out)
        for i in reader.indices[: args.previews]:
            print(f"preview: {draw_scene_preview(reader, i, preview_path(args.out, i))}")
    return 0


def _preview(args) -> int:
    from simgen.dataset.layout import preview_path
    from simgen.dataset.observation_reader import ObservationReader
    from simgen.preview import draw_scene_preview

    reader = ObservationReader(args.dir)
    indices = args.scenes if args.scenes else reader.indices[: args.first]
    for i in indices:
        path = Path(args.out) / f"scene_{i:06d}.png" if args.out else preview_path(args.dir, i)
        print(draw_scene_preview(reader, i, path, view=args.view))
    return 0


def _info(args) -> int:
    from simgen.info import dataset_info

    print(dataset_info(args.dir))
    return 0


def _verify(args) -> int:
    from simgen.dataset.verify import verify_dataset

    report = verify_dataset(args.dir, progress=sys.stderr.isatty())
    print(report.text())
    return 0 if report.ok else 1


def _export(args) -> int:
    if args.format == "nocs":
        from simgen.dataset.export_nocs import export_nocs

        if args.depth_scale is not None:
            raise ValueError("--depth-scale applies to --format bop (NOCS depth is always uint16 mm)")
        summary = export_nocs(args.dir, args.out, split=args.split or "test", no_color=args.no_color,
                              progress=sys.stderr.isatty())
    else:
        from simgen.dataset.export_bop import DEFAULT_DEPTH_SCALE, export_bop

        summary = export_bop(args.dir, args.out, split=args.split or "test", no_color=args.no_color,
                             depth_scale=DEFAULT_DEPTH_SCALE if args.depth_scale is None else args.depth_scale,
                             progress=sys.stderr.isatty())
    print(summary.text())
    return 0


def _recipe_show(args) -> int:
    import yaml

    from simgen.config import as_plain_dict
    from simgen.recipe import load_recipe

    recipe = load_recipe(args.file)
    print(f"# {args.file} with every default filled in (simgen recipe show)")
    print(yaml.safe_dump(as_plain_dict(recipe), sort_keys=False, default_flow_style=None, allow_unicode=True), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="simgen", description="Cluttered tabletop depth scenes -> unlabeled partial clouds.")
    sub = parser.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate a dataset")
    g.add_argument("--scene", required=True, help="recipe YAML, e.g. scenes/tabletop.yaml")
    g.add_argument("--num-scenes", type=int, required=True)
    g.add_argument("--out", required=True, help="output folder (new or empty, or an interrupted run with --resume)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=1, help="worker processes (with --backend ray: Ray workers, one CPU each)")
    g.add_argument("--backend", choices=["process", "ray"], default="process",
                   help="process: worker processes on this machine; ray: Ray tasks, on a local Ray instance or the cluster at --address")
    g.add_argument("--address", help="with --backend ray: the cluster's address (HOST:PORT that `ray start --head` prints, or auto); "
                                     "default: start a local Ray instance with --workers CPUs")
    g.add_argument("--resume", action="store_true", help="complete an interrupted run in --out (kept scenes are checked; bad ones are written again)")
    g.add_argument("--depth-model", choices=["clean", "kinect"], help="override the recipe's sensor.depth_model")
    g.add_argument("--cache-dir", help="collision-shape cache (default $SIMGEN_CACHE or ~/.cache/simgen)")
    g.add_argument("--previews", type=int, default=0, metavar="N", help="also draw previews of the first N scenes")
    g.set_defaults(func=_generate)

    p = sub.add_parser("preview", help="draw PNG previews of scenes")
    p.add_argument("dir")
    p.add_argument("--scenes", type=int, nargs="*", help="scene indices (default: the first --first)")
    p.add_argument("--first", type=int, default=4)
    p.add_argument("--view", type=int, default=0)
    p.add_argument("--out", help="folder for the PNGs (default DIR/previews)")
    p.set_defaults(func=_preview)

    i = sub.add_parser("info", help="summarise a dataset")
    i.add_argument("dir")
    i.set_defaults(func=_info)

    v = sub.add_parser("verify", help="check a dataset's files against its manifest; exit 1 naming each bad file")
    v.add_argument("dir")
    v.set_defaults(func=_verify)

    e = sub.add_parser("export", help="write a dataset in the NOCS (REAL275) or BOP-scenewise layout (docs/formats.md)")
    e.add_argument("--format", required=True, choices=["nocs", "bop"])
    e.add_argument("dir", help="a dataset made by simgen generate")
    e.add_argument("out", help="new or empty output folder")
    e.add_argument("--split", help="nocs: test (default) or train (real/<split>); bop: test (default), val or train")
    e.add_argument("--no-color", action="store_true",
                   help="export depth, masks and ground truth only (needed when the dataset has no colour)")
    e.add_argument("--depth-scale", type=float, help="bop: mm per stored depth unit (default 0.1)")
    e.set_defaults(func=_export)

    r = sub.add_parser("recipe", help="work with scene recipes")
    rsub = r.add_subparsers(dest="recipe_command", required=True)
    show = rsub.add_parser("show", help="print a recipe as YAML with every default filled in")
    show.add_argument("file", help="recipe YAML, e.g. scenes/tabletop.yaml")
    show.set_defaults(func=_recipe_show)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except (ConfigError, FileNotFoundError, ValueError, RuntimeError, KeyError) as exc:
        print(f"simgen {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
