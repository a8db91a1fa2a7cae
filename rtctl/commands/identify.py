"""`rtctl identify LOG.csv`: fit the plant's physical model to a logged run, write the model."""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.commands.common import add_overwrite_arg


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="fit the valve and cylinder model to a logged run (grey box)",
                       description="Fit the valve flow gain, null bias, spool time constant, delay, "
                                   "leakage, spring and seal friction of the simulated plant's model to "
                                   "a logged run (scenario identify), driven by the logged current; "
                                   "report each with its standard error, the fit on a validation log, "
                                   "and write a config overlay whose model: the next run's controllers use.")
    p.add_argument("log", metavar="LOG.csv", help="per-cycle log of rtctl hil --log or rtctl run --log")
    p.add_argument("--validate", metavar="LOG2.csv", help="a second log to report the fit %% on")
    p.add_argument("--config", help="the config the run used (default: configs/testbed.yaml); its model "
                   "section is the starting point and holds what the log cannot tell")
    p.add_argument("--model-out", metavar="YAML", help="write a config overlay (extends --config) with the "
                   "identified model and a narrowed uncertainty set")
    p.add_argument("--out", metavar="DIR|YAML", help="directory for the residual plots (and model.yaml "
                   "when --model-out is not given); a path ending in .yaml is taken as --model-out")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_overwrite_arg(p, "--model-out, the --out files")
    p.set_defaults(func=main)


def _outputs(args: argparse.Namespace) -> tuple[Path | None, Path | None]:
    """(model overlay path, plots dir) from --model-out / --out."""
    from rtctl.core.schema import ConfigError

    model, plots = (Path(args.model_out) if args.model_out else None), None
    if args.out:
        out = Path(args.out)
        if out.suffix in (".yaml", ".yml"):
            if model is not None:
                raise ConfigError("--out FILE.yaml and --model-out both name the model file; give one")
            model = out
        else:
            if out.exists() and not out.is_dir():
                raise ConfigError(f"--out {out}: exists and is not a directory")
            plots = out
            model = model or out / "model.yaml"
    if model is not None and model.is_dir():
        raise ConfigError(f"--model-out {model}: is a directory")
    # before the fit: an output that cannot be written costs no fit
    from rtctl.commands.common import check_output_file, check_output_files

    if plots is not None:
        from rtctl.studies.plotting import require_matplotlib
        require_matplotlib("--out")
        check_output_files(plots, ["residuals.png"] + (["validation.png"] if args.validate else []), "--out",
                           args.overwrite)
    if model is not None:
        check_output_file(model, "--model-out" if args.model_out else "--out", args.overwrite)
    return model, plots


def main(args: argparse.Namespace) -> int:
    from rtctl.commands.common import load
    from rtctl.core.text import dump_json
    from rtctl.studies.identification.checks import refusals, wider_than_prior
    from rtctl.studies.identification.output import NARROW_SIGMAS

    from rtctl.core.extras import require

    require("study", "rtctl identify")
    config = load(args)
    model_path, plots = _outputs(args)
    log, result = _identify(args, config)
    refused = refusals(result)
    files = [] if refused else _write_outputs(args, config, result, model_path, plots)
    summary = result.summary()
    summary["refused"] = refused
    summary["not_narrowed"] = wider_than_prior(result, config.uncertainty, NARROW_SIGMAS)
    if summary["validation"]:
        summary["validation"] = {k: v for k, v in summary["validation"].items() if k != "trace"}
    summary["files"] = files
    if args.json:
        print(dump_json(summary))
    else:
        _print_result(log, result, files)
        for k, why in summary["not_narrowed"].items():
            print(f"  {k}: {why}")
    if refused:
        from rtctl.commands.common import error
        from rtctl.core.exit_codes import EXIT_CONFIG
        error(f"{log.source}: not written: {refused[0]}" + (f" (and {len(refused) - 1} more)" if len(refused) > 1 else ""))
        return EXIT_CONFIG
    return 0


def _identify(args: argparse.Namespace, config):
    """Read the log (and the validation log), check their excitation, fit the model."""
    from rtctl.studies.identification.fit import held_spread, identify
    from rtctl.studies.identification.checks import check_force, force_limit_n
    from rtctl.studies.identification.log import LogError, check_excitation, read_log
    from rtctl.core.schema import ConfigError
    from rtctl.runtime.supervisor import STATE_NAMES

    running = STATE_NAMES.index("running")
    period = config.loop.period_s
    limit_n = force_limit_n(config.model, config.uncertainty, config.encoder.resolution_m)
    try:
        log = read_log(args.log, period, running_state=running)
        check_force(args.log, limit_n)   # before the fit: a disturbed log costs no fit
        check_excitation(log, resolution_m=config.encoder.resolution_m,
                         current_limit_a=config.limits.current_limit_a, min_duration_s=2.0)
        validation = None
        if args.validate:
            validation = read_log(args.validate, period, running_state=running)
            check_force(args.validate, limit_n)
            check_excitation(validation, resolution_m=config.encoder.resolution_m,
                             current_limit_a=config.limits.current_limit_a, min_duration_s=1.0)
        result = identify(log, config.model, resolution_m=config.encoder.resolution_m,
                          validation=validation, spread=held_spread(config.model, config.uncertainty))
    except (LogError, ValueError) as exc:
        raise ConfigError(str(exc)) from None
    return log, result


def _write_outputs(args: argparse.Namespace, config, result, model_path: Path | None,
                   plots: Path | None) -> list[str]:
    """The model overlay and the residual plots asked for; the paths written."""
    from rtctl.config import default_config_path

    files = []
    if model_path is not None:
        from rtctl.studies.identification.output import overlay_text

        model_path.parent.mkdir(parents=True, exist_ok=True)
        model_path.write_text(overlay_text(result, args.config or default_config_path(), model_path,
                                           config.uncertainty), encoding="utf-8")
        files.append(str(model_path))
    if plots is not None:
        from rtctl.studies.identification.output import plot_residuals

        from rtctl.studies.plotting import provenance
        footer = provenance(config.source, f"log {Path(args.log).name}",
                            *([f"validation {Path(args.validate).name}"] if args.validate else []))
        files += plot_residuals(result, plots, footer)
    return files


def _print_result(log, result, files: list[str]) -> None:
    """The fit as text: the parameters with their standard errors, correlations, validation."""
    print(f"identified from {log.source}: {result.segments} segments of 0.1 s, residual "
          f"{result.residual_rms_m * 1e6:.3g} um RMS, fit {result.fit_percent:.2f} % ({result.wall_s:.1f} s)")
    print(f"  {'parameter':24s} {'value':>12s} {'se (fit)':>10s} {'se (held)':>10s} {'prior':>10s}")
    for k in result.names:
        prior = result.prior.get(k)
        print(f"  {k:24s} {result.values[k]:12.5g} {result.se[k]:10.3g} {result.se_held.get(k, 0.0):10.3g} "
              f"{'-' if prior is None else f'{prior:.5g}':>10s}")
    print("  correlation: " + "  ".join(f"{n.split('_')[0]:>7s}" for n in result.names))
    for n, row in zip(result.names, result.correlation):
        print(f"    {n.split('_')[0]:>10s} " + "  ".join(f"{c:7.3f}" for c in row))
    for k, info in result.not_identified.items():
        print(f"  {k}: {info['reason']}")
    if result.validation:
        v = result.validation
        print(f"  validation on {v['log']}: fit {v['fit_percent']:.2f} % ({v['segments']} simulations of "
              f"{v['segment_s']:g} s from the measured position), error {v['rms_error_um']:.3g} um RMS")
    for f in files:
        print(f"  wrote {f}")
