"""`causalvad export-nuscenes | convert-nuscenes`: the world as a nuScenes dataset, and a nuScenes
dataroot as a store (both through the official nuscenes-devkit, the [nuscenes] extra)."""

from __future__ import annotations

from causalvad.cli.common import add_command
from causalvad.data.nuscenes_convert import convert_nuscenes
from causalvad.data.nuscenes_export import export_nuscenes
from causalvad.data.nuscenes_export_pairs import PAIRS_VERSION, export_pairs_nuscenes
from causalvad.jsonfile import dumps


def register(sub) -> None:
    p = add_command(sub, "export-nuscenes", _cmd_export_nuscenes,
                    help="write a store split (or every split of a pairs folder) as a nuScenes dataset the official devkit opens",
                    description="Write a store split (val, a cf_* suite, ...) as a nuScenes dataroot, or with --pairs every "
                                "intervention of a pairs folder as OUT/NAME (each arm a one-frame scene). Each root holds "
                                "causalvad_tokens.json, the nuScenes sample token -> store token map an external planner's "
                                "predictions file needs (docs/external_planners.md).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="store folder (its --split is exported)")
    src.add_argument("--pairs", help="paired-intervention folder: every intervention is exported to OUT/NAME")
    p.add_argument("--split", default="val", help="with --data: split to export (default val; a counterfactual suite: cf_jaywalk, ...)")
    p.add_argument("--out", required=True, help="nuScenes dataroot to write (with --pairs: the folder of one root per intervention)")
    p.add_argument("--version", default=None,
                   help="nuScenes version name of the written tables (default v1.0-mini; with --pairs v1.0-trainval, "
                        "whose scene names leave room for about 400 pairs per intervention)")

    p = add_command(sub, "convert-nuscenes", _cmd_convert_nuscenes,
                    help="build a store from a nuScenes dataroot with the nuscenes-devkit")
    p.add_argument("--dataroot", required=True, help="nuScenes dataroot (the folder holding the version's tables)")
    p.add_argument("--version", default="v1.0-trainval", help="nuScenes version (default v1.0-trainval)")
    p.add_argument("--out", required=True, help="store folder to write")
    p.add_argument("--split", default="train", help="train | val | mini_train | mini_val (an export of the world: export)")
    p.add_argument("--images", choices=("lazy", "copy"), default="lazy",
                   help="lazy: the store references the camera JPEGs and reads them on access (default); copy: decode them into the shards")


def _cmd_export_nuscenes(args) -> int:
    if args.pairs is not None:
        result = export_pairs_nuscenes(args.pairs, args.out, version=args.version or PAIRS_VERSION)
    else:
        result = export_nuscenes(args.data, args.split, args.out, version=args.version or "v1.0-mini")
    print(dumps(result, indent=1))
    return 0


def _cmd_convert_nuscenes(args) -> int:
    print(dumps(convert_nuscenes(args.dataroot, args.version, args.out, split=args.split, images=args.images), indent=1))
    return 0
