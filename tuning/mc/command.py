"""`omnijax mc` and `omnijax export-sample`."""

from __future__ import annotations


def add_parser(sub) -> None:
    m = sub.add_parser("mc", help="Monte Carlo over sampled scenarios, with confidence intervals")
    m.add_argument("--config", required=True, help="TOML config with distribution tables and [sampling]")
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


def satisfaction_table(result: dict, confidence: float) -> str:
    """The terminal table of P(constraints hold) by family, the certificate and the rare-event line."""
    lines = [f"{'family':8s} {'holds':>9s} {'n':>9s} {'p_hat':>8s}  Clopper-Pearson {confidence:.0%}   Wilson"]
    for name, r in result["satisfaction"].items():
        cp, wi = r["clopper_pearson"], r["wilson"]
        lines.append(
            f"{name:8s} {r['successes']:9d} {r['n']:9d} {r['p_hat']:8.4f}  [{cp[0]:.4f}, {cp[1]:.4f}]  "
            f"[{wi[0]:.4f}, {wi[1]:.4f}]"
        )
    cert = result["certificate"]
    verdict = "certified" if cert["certified"] else "NOT certified"
    lines.append(
        f"P(violation) <= {cert['eps']:g} at confidence {1 - cert['beta']:g}: {verdict} "
        f"(upper bound {cert['violation_upper_bound']:.3g}; {cert['n_needed_with_zero_failures']} samples "
        f"needed with zero failures); numerical failures: {result['numerical_failures']}"
    )
    if "rare_event" in result:
        r = result["rare_event"]
        lo, hi = r["interval"]
        lines.append(
            f"rare event (cross-entropy IS, {r['n_rollouts']} rollouts): P(violation) = {r['p_violation']:.3g} "
            f"+- {r['std_error']:.2g} (std error), {r['confidence']:.0%} interval [{lo:.3g}, {hi:.3g}]"
            + ("" if r["converged"] else "; NOT converged: no level reached the failure region")
        )
    return "\n".join(lines)


def mc_command(args) -> int:
    import numpy as np

    from tuning import mc

    config = mc.load(args.config, n=args.n, chunk_size=args.chunk_size, seed=args.seed)
    result = mc.run(config, args.out, progress=not args.quiet, plots=not args.no_plots)
    print(satisfaction_table(result, config.sampling.confidence))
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
