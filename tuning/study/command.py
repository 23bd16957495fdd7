"""`omnijax study`: the paper reproduced and its open questions answered, in one resumable report."""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    st = sub.add_parser("study", help="reproduce the paper and answer its open questions; writes a report")
    st.add_argument("--config", help="a study TOML (default: the built-in study, docs/study/configs/study.toml)")
    st.add_argument("--out", default="runs/study", help="output folder; a rerun resumes (default: runs/study)")
    st.add_argument("--scale", type=float, default=1.0, help="multiplies every sample count (default 1)")
    st.add_argument(
        "--only",
        nargs="+",
        metavar="PART",
        help="run only these parts: paper mc tune sweeps baselines saturation sensing",
    )
    st.add_argument("--readme", help="also rewrite the study block of this README from the report")
    st.add_argument(
        "--export-configs", metavar="DIR", help="write the study config and each part's config into DIR, run nothing"
    )
    st.add_argument("--quiet", action="store_true", help="no progress bars")
    st.set_defaults(func=command)


def command(args) -> int:
    from tuning.study import config, runner

    st = config.load(args.config, args.scale) if args.config else config.from_dict(config.DEFAULT, args.scale)
    if args.export_configs:
        config.export_configs(st, args.export_configs)
        print(f"wrote {args.export_configs}/study.toml and the configs of its parts")
        return 0
    runner.run(st, args.out, only=args.only, progress=not args.quiet)
    print((Path(args.out) / "headline.md").read_text(), end="")
    if args.readme:
        runner.update_readme(args.readme, Path(args.out))
        print(f"updated the study block of {args.readme}")
    print(f"wrote {args.out}/report.md, headline.md, study.json, manifest.json and the figures")
    return 0
