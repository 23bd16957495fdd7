"""`omnijax mc` and `omnijax export-sample`."""

from __future__ import annotations


def add_parser(sub) -> None:
    m = sub.add_parser("mc", help="Monte Carlo over sampled scenarios, with confidence intervals")
    m.add_argument("--config", help="TOML config with distribution tables and [sampling] (or --system)")
    m.add_argument("--out", default="runs/mc", help="output folder; a rerun resumes (default: runs/mc)")
    m.add_argument("--n", type=int, help="number of samples (overrides [sampling] n)")
    m.add_argument("--chunk-size", type=int, help="samples per compiled batch (overrides [sampling])")
    m.add_argument("--seed", type=int, help="overrides [sampling] seed")
    m.add_argument("--no-plots", action="store_true")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=mc_command)
    e = sub.add_parser("export-sample", help="write one Monte Carlo sample as a config for simulate")
    e.add_argument("run", help="the --out folder of an mc run")
    e.add_argument("index", type=int)
    e.add_argument("--out", help="TOML file to write (default: RUN/sample_INDEX.toml)")
    e.set_defaults(func=export_command)


def satisfaction_table(result: dict, confidence: float, run: str = "RUN") -> str:
    """The terminal table of violations and P(violation) by family (`tuning.mc.fmt`), the
    certificate, the violating samples (`omnijax export-sample` reproduces each from `run`) and the
    rare-event line."""
    from tuning.mc import fmt

    c = f"{100 * confidence:g} %"
    rows = [("family", "violations", "n", f"P(violation) [{c} Clopper-Pearson]", f"[{c} Wilson]", "P(hold)")]
    for name, r in result["satisfaction"].items():
        rows.append(
            (name, str(r["n"] - r["successes"]), str(r["n"]), fmt.p_violation(r), fmt.p_violation(r, "wilson"))
            + (fmt.number(r["p_hat"], *r["clopper_pearson"])[0],)
        )
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    lines = [
        "  ".join(v.rjust(w) if k in (1, 2) else v.ljust(w) for k, (v, w) in enumerate(zip(row, widths))).rstrip()
        for row in rows
    ]
    cert = result["certificate"]
    verdict = "certified" if cert["certified"] else "NOT certified"
    lines.append(
        f"P(violation) <= {cert['eps']:g} at confidence {1 - cert['beta']:g}: {verdict} "
        f"({cert['failures']} violations in {cert['n']}; "
        f"one-sided upper bound {fmt.bound(cert['violation_upper_bound'])}; "
        f"{cert['n_needed_with_zero_failures']} samples needed with zero failures); "
        f"numerical failures: {result['numerical_failures']}"
    )
    listed = result.get("violating_samples", [])
    lines += fmt.violating_lines(listed, cert["failures"], f"omnijax export-sample {run} INDEX")
    if "rare_event" in result:
        r = result["rare_event"]
        lines.append(
            f"rare event (cross-entropy IS, {r['n_rollouts']} rollouts): {fmt.rare_event(r)}"
            + ("" if r["converged"] else "; NOT converged: no level reached the failure region")
        )
    return "\n".join(lines)


def mc_command(args) -> int:
    from tuning import system_file

    if system_file.wanted(args, config_required=True):  # a user's system (tuning.system_commands)
        from tuning import system_commands

        return system_commands.command(args, "mc")
    import numpy as np

    from tuning import mc

    config = mc.load(args.config, n=args.n, chunk_size=args.chunk_size, seed=args.seed)
    result = mc.run(config, args.out, progress=not args.quiet, plots=not args.no_plots)
    print(satisfaction_table(result, config.sampling.confidence, args.out))
    rate = np.format_float_positional(result["timing"]["sample_steps_per_s"], precision=3)
    print(f"{rate} sample-steps/s; wrote {args.out}/summary.json, samples.npz, manifest.json")
    return 0


def export_command(args) -> int:
    from tuning import io, mc

    d = mc.sample_config(args.run, args.index)
    out = args.out or f"{args.run}/sample_{args.index}.toml"
    io.write_toml(out, d)
    print(f"wrote {out}: omnijax simulate --config {out}")
    return 0
