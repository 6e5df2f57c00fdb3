"""The ``qlog`` command line: parse, make one library call, render text or ``--json``.

Exit codes: 0 success, 1 bad data (one line on stderr), 2 bad usage (including an output path that
cannot be written), 3 internal error (one line; ``--debug`` shows the traceback), 130 interrupted.
``--json`` puts machine-readable results on stdout; human summaries go to stderr.
"""

from __future__ import annotations

import functools
import io
import json
import math
import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from qlog._version import __version__
from qlog.errors import QlogError

EXAMPLES = {
    "import": "qlog import sample_logs/hover/flight.bin --vehicle sample_logs/hover/vehicle.toml -o hover.qlog",
    "info": "qlog info hover.qlog      |  qlog info ../shared/data/real --json",
    "simulate": "qlog simulate --scenario figure8 --effect linear_drag:d=0.4,0.4,0.1 --seed 1 -o out/fig8",
    "demo": "qlog demo -o demo_out",
    "fit": "qlog fit sample_logs/fast_figure8_drag/flight.qlog --vehicle sample_logs/fast_figure8_drag/vehicle.toml "
           "--target accel --model ssgpr -o model.json --png fit.png",
    "export": "qlog export model.json --c model_c/",
    "gap": "qlog gap sample_logs/figure8_drag/flight.qlog --vehicle sample_logs/figure8_drag/vehicle.toml "
           "-o gap_out --png",
    "view": "qlog view sample_logs/hover/flight.bin --vehicle sample_logs/hover/vehicle.toml -o hover.rrd",
    "spectrogram": "qlog spectrogram sample_logs/hover/flight.bin --vehicle sample_logs/hover/vehicle.toml "
                   "--png hover_spectrogram.png",
    "notch": "qlog notch sample_logs/hover/flight.bin --vehicle sample_logs/hover/vehicle.toml "
             "--export betaflight -o rpm_filter.txt",
}


class _Group(click.Group):
    """The one place errors become exit codes: nothing reaches a user as a traceback without --debug.

    ``QlogError``: ``qlog: error: MESSAGE``, exit ``e.exit_code`` (1 bad data, 2 an unwritable output).
    Click's usage errors keep their exit 2. Anything else is a bug: one line naming the exception, exit 3.
    """

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        # remembered before parsing, so a failure before the command runs still honours a command's --debug
        ctx.meta["qlog.debug_arg"] = "--debug" in args
        return super().parse_args(ctx, args)

    def invoke(self, ctx: click.Context) -> Any:
        with warnings.catch_warnings():
            if not _debug_requested(ctx):
                # numpy/scipy/numba RuntimeWarnings are not a user's message; --debug shows them
                warnings.simplefilter("ignore")
            return self._invoke_guarded(ctx)

    def _invoke_guarded(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise  # click's own: usage errors (exit 2) and ctx.exit()
        except QlogError as e:
            if _debug_requested(ctx):
                raise
            click.echo(f"qlog: error: {_one_line(e)}", err=True)
            ctx.exit(e.exit_code)
        except BrokenPipeError:
            _silence_stdout()
            ctx.exit(1)
        except KeyboardInterrupt:
            ctx.exit(130)
        except Exception as e:
            if _debug_requested(ctx):
                raise
            click.echo(f"qlog: internal error: {type(e).__name__}: {_one_line(e)} "
                       "(rerun with --debug for the traceback)", err=True)
            ctx.exit(3)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or "(no message)"


def _silence_stdout() -> None:
    """After a closed pipe (``qlog info --json | head``), keep Python's exit-time flush quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, io.UnsupportedOperation):
        pass


def _debug_requested(ctx: click.Context) -> bool:
    return bool(ctx.obj and ctx.obj.get("debug")) or bool(ctx.meta.get("qlog.debug_arg"))


def _emit(ctx: click.Context, result: Any, text: Callable[[Any], str], as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(result, indent=None, allow_nan=False, default=_json_default))
    else:
        click.echo(text(result), err=True)


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def common(fn: Callable) -> Callable:
    """--json and --debug on every command."""
    @click.option("--json", "as_json", is_flag=True, help="Machine-readable result on stdout.")
    @click.option("--debug", is_flag=True, help="Show a traceback on errors.")
    @functools.wraps(fn)
    def wrapper(*args: Any, debug: bool = False, **kwargs: Any) -> Any:
        ctx = click.get_current_context()
        ctx.ensure_object(dict)["debug"] = debug or ctx.obj.get("debug", False)
        return fn(*args, **kwargs)

    return wrapper


class _FiniteFloat(click.types.FloatParamType):
    """A float option that refuses nan and inf (click's float and range checks let them through)."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return rv


class _FiniteRange(_FiniteFloat, click.FloatRange):
    """A finite float within a click range."""


def _finite(min: float | None = None, max: float | None = None, **kw: bool) -> click.ParamType:
    return _FiniteFloat() if min is None and max is None else _FiniteRange(min, max, **kw)


def _output(folder: bool = False) -> Callable[[click.Context, click.Parameter, Any], Any]:
    """Click callback: an output path that cannot be written fails now (OutputError, exit 2), before any work."""
    def check(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
        if value is not None:
            from qlog.atomic import check_output
            check_output(value, folder=folder)
        return value

    return check


def _model_file(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    """Click callback: a model path must be a readable regular file (a FIFO or device would block the read)."""
    if value is not None:
        from qlog.io import check_source
        check_source(value, what="a model file (model.json)", folder_ok=False)
    return value


def _parse_map(ctx: click.Context, param: click.Parameter, value: tuple[str, ...]) -> dict[str, str]:
    out = {}
    for item in value:
        stream, eq, topic = item.partition("=")
        if not eq or not stream or not topic:
            raise click.BadParameter(f"{item!r}: expected STREAM=TOPIC, e.g. imu=/mavros/imu/data")
        out[stream.strip()] = topic.strip()
    return out


def source_options(fn: Callable) -> Callable:
    """--vehicle, the raw-scale flags, --map and --segment, for every command that reads a source."""
    fn = click.option("--segment", type=click.IntRange(min=1), default=None,
                      help="Use only flight N (take-off to landing) of a multi-flight log.")(fn)
    fn = click.option("--map", "mapping", multiple=True, callback=_parse_map,
                      help="STREAM=TOPIC override, e.g. imu=/some/topic (repeatable).")(fn)
    fn = click.option("--accel-scale", type=_finite(), help="Accelerometer m/s^2 per LSB (raw logs).")(fn)
    fn = click.option("--gyro-scale", type=_finite(), help="Gyro rad/s per LSB (raw logs).")(fn)
    fn = click.option("--vehicle", type=click.Path(dir_okay=False, path_type=Path),
                      help="vehicle.toml: mass, inertia, rotors, thrust curve, [imu] scales.")(fn)
    return fn


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="qlog")
@click.option("--debug", is_flag=True, help="Show a traceback on errors.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """qlog: quadrotor flight-log analysis and offline model fitting.

    \b
    Example:
      qlog demo -o demo_out
    """
    ctx.ensure_object(dict)["debug"] = debug


def _parse_align(ctx: click.Context, param: click.Parameter, value: str) -> str | float:
    if value in ("auto", "none", "clock"):
        return value
    try:
        offset = float(value)
    except ValueError:
        offset = math.nan
    if not math.isfinite(offset):
        raise click.BadParameter(f"{value!r}: expected auto, none, clock or a finite offset in seconds")
    return offset


align_option = click.option(
    "--align", default="auto", show_default=True, callback=_parse_align,
    help="Several sources: auto (by content: body rates, specific force, thrust), none, clock (shared clock), "
         "or the offset in s of the later sources on the first one's clock.")


@main.command("import", epilog=f"\b\nExample:\n  {EXAMPLES['import']}\n  qlog import fc.bin mocap.mcap "
                             "--vehicle vehicle.toml -o merged.qlog")
@click.argument("srcs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, callback=_output(folder=True),
              help="Output NAME.qlog directory.")
@align_option
@source_options
@common
def import_cmd(srcs: tuple[Path, ...], output: Path, align: str | float, vehicle: Path | None,
               gyro_scale: float | None, accel_scale: float | None, mapping: dict[str, str], segment: int | None,
               as_json: bool) -> None:
    """Import flight logs (several recorders of one flight are merged and aligned) into NAME.qlog."""
    from qlog.app.pipeline import import_flight
    from qlog.app.render import info_text
    result = import_flight(list(srcs) if len(srcs) > 1 else srcs[0], output, vehicle=vehicle,
                           gyro_scale=gyro_scale, accel_scale=accel_scale, mapping=mapping, segment=segment,
                           progress_label="import", align=align)
    _emit(click.get_current_context(), result, info_text, as_json)


@main.command("info", epilog=f"\b\nExample:\n  {EXAMPLES['info']}")
@click.argument("src", type=click.Path(exists=True, path_type=Path))
@source_options
@common
def info_cmd(src: Path, vehicle: Path | None, gyro_scale: float | None, accel_scale: float | None,
             mapping: dict[str, str], segment: int | None, as_json: bool) -> None:
    """Streams, rates, duration, gaps and the integrity report of a log, a flight, or every log in a folder."""
    from qlog.app.pipeline import info_many
    from qlog.app.render import info_text
    results = info_many(src, vehicle=vehicle, gyro_scale=gyro_scale, accel_scale=accel_scale, mapping=mapping,
                        segment=segment)
    failed = False
    for r in results:
        failed |= r.get("status") == "error"
        if as_json:
            click.echo(json.dumps(r, allow_nan=False, default=_json_default))
        else:
            click.echo(info_text(r), err=True)
    if failed:
        click.get_current_context().exit(1)


@main.command("simulate", epilog=f"\b\nExample:\n  {EXAMPLES['simulate']}")
@click.option("--scenario", required=True, help="hover, figure8, fast_figure8, yaw_steps, yaw_sweep, dash.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, callback=_output(folder=True),
              help="Output folder: flight.bin or flight.qlog, vehicle.toml (nominal), truth.json.")
@click.option("--effect", "effects", multiple=True, help="Hidden effect NAME:PARAM=V[,V..] (repeatable).")
@click.option("--format", "fmt", type=click.Choice(["sdlog", "flight"]), default="sdlog", show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--duration", type=_finite(min=0, min_open=True, max=3600), default=None,
              help="Seconds (default: the scenario's).")
@click.option("--vehicle", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Nominal vehicle.toml (default: the built-in 1.1 kg quad).")
@click.option("--imu-rate", type=_finite(min=50, max=40000), default=2000.0, show_default=True, help="IMU rate, Hz.")
@click.option("--odom-rate", type=_finite(min=1, max=2000), default=100.0, show_default=True,
              help="Odometry (motion capture) rate, Hz.")
@click.option("--no-vibration", is_flag=True, help="No rotor-harmonic vibration in the IMU.")
@common
def simulate_cmd(scenario: str, output: Path, effects: tuple[str, ...], fmt: str, seed: int,
                 duration: float | None, vehicle: Path | None, imu_rate: float, odom_rate: float,
                 no_vibration: bool, as_json: bool) -> None:
    """Simulate a closed-loop flight with known truth (and optional hidden effects)."""
    from qlog.app.pipeline import simulate_to
    from qlog.app.render import simulate_text
    try:
        result = simulate_to(scenario, output, effects=effects, fmt=fmt, seed=seed, duration_s=duration,
                             vehicle=vehicle, imu_rate_hz=imu_rate, odom_rate_hz=odom_rate,
                             vibration=not no_vibration)
    except ValueError as e:
        raise click.UsageError(str(e)) from e
    _emit(click.get_current_context(), result, simulate_text, as_json)


def _load(src: Path | tuple[Path, ...], vehicle: Path | None, gyro_scale: float | None,
          accel_scale: float | None, mapping: dict[str, str], segment: int | None, align: str | float = "auto"):
    from qlog.app.pipeline import load_sources
    return load_sources(list(src) if isinstance(src, tuple) else src, vehicle, gyro_scale, accel_scale, mapping,
                        segment, align)


@main.command("spectrogram", epilog=f"\b\nExample:\n  {EXAMPLES['spectrogram']}")
@click.argument("src", type=click.Path(exists=True, path_type=Path))
@click.option("--axis", "axes", multiple=True,
              type=click.Choice(["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"]),
              help="IMU axis (repeatable; default all present).")
@click.option("--harmonics", type=click.IntRange(1, 20), default=6, show_default=True)
@click.option("--window", "window_s", type=_finite(min=0.01), default=None,
              help="STFT window, s (default: ~2 Hz resolution).")
@click.option("--png", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="Write a PNG figure.")
@click.option("--rerun", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="Add the spectrogram to this Rerun .rrd (created or extended).")
@source_options
@common
def spectrogram_cmd(src: Path, axes: tuple[str, ...], harmonics: int, window_s: float | None, png: Path | None,
                    rerun: Path | None, vehicle: Path | None, gyro_scale: float | None, accel_scale: float | None,
                    mapping: dict[str, str], segment: int | None, as_json: bool) -> None:
    """IMU spectrogram with each rotor's harmonic lines, alias-aware, scored in dB above background."""
    from qlog.app.render import spectrogram_text
    from qlog.app.vibration import spectrogram
    flight = _load(src, vehicle, gyro_scale, accel_scale, mapping, segment)
    report = spectrogram(flight, axes or None, harmonics, window_s, png, rerun=rerun)
    _emit(click.get_current_context(), report.to_dict() if as_json else report, spectrogram_text, as_json)


@main.command("notch", epilog=f"\b\nExample:\n  {EXAMPLES['notch']}")
@click.argument("src", type=click.Path(exists=True, path_type=Path))
@click.option("--q", type=_finite(min=0.1, max=100), default=5.0, show_default=True, help="Notch Q.")
@click.option("--harmonics", type=click.IntRange(1, 16), default=6, show_default=True)
@click.option("--formula", type=click.Choice(["px4", "betaflight"]), default="px4", show_default=True)
@click.option("--rpm-smoothing", "rpm_smoothing", type=_finite(min=0, max=10), default=None,
              help="Exponential RPM smoothing time constant, s (default: 0.02 for commanded RPM, 0 measured).")
@click.option("--mode", type=click.Choice(["static", "dynamic", "both"]), default="both", show_default=True)
@click.option("--optimize", is_flag=True, help="Choose Q and harmonics under a phase-lag budget.")
@click.option("--phase-budget", type=_finite(min=1, max=360), default=30.0, show_default=True,
              help="Phase-lag budget at 30 Hz, degrees (with --optimize).")
@click.option("--export", "export", type=click.Choice(["px4", "ardupilot", "betaflight", "c", "json"]), default=None)
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
              help="Export file (folder for --export c).")
@click.option("--rerun", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="Add the filter responses to this Rerun .rrd (created or extended).")
@source_options
@common
def notch_cmd(src: Path, q: float, harmonics: int, formula: str, rpm_smoothing: float | None, mode: str,
              optimize: bool, phase_budget: float, export: str | None, output: Path | None, rerun: Path | None,
              vehicle: Path | None, gyro_scale: float | None, accel_scale: float | None,
              mapping: dict[str, str], segment: int | None, as_json: bool) -> None:
    """Design static and RPM-tracking notch filters, evaluate them on the log, export firmware settings."""
    from qlog.app.render import notch_text
    from qlog.app.vibration import notch
    if export and output is None:
        raise click.UsageError("--export needs -o OUT")
    if output is not None:
        from qlog.atomic import check_output
        check_output(output, folder=export == "c")
    flight = _load(src, vehicle, gyro_scale, accel_scale, mapping, segment)
    result = notch(flight, q=q, harmonics=harmonics, formula=formula, rpm_smoothing_s=rpm_smoothing, mode=mode,
                   optimize=optimize, phase_budget_deg=phase_budget, export=export, out=output, source=str(src),
                   rerun=rerun)
    _emit(click.get_current_context(), result.to_dict() if as_json else result, notch_text, as_json)


@main.command("fit", epilog=f"\b\nExample:\n  {EXAMPLES['fit']}\n  qlog fit other.qlog --vehicle v.toml --apply model.json")
@click.argument("srcs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--target", type=click.Choice(["accel", "angular"]), default="accel", show_default=True,
              help="accel: thesis (4.64), m/s^2; angular: (5.11), rad/s^2.")
@click.option("--model", type=click.Choice(["linear", "ssgpr"]), default="ssgpr", show_default=True)
@click.option("--features", default="v", show_default=True,
              help="Comma-separated inputs: p, v, v_b, yaw, uz, w, rpm, const.")
@click.option("--n-features", type=click.IntRange(1, 2000), default=50, show_default=True,
              help="SSGPR random frequencies.")
@click.option("--optimize", is_flag=True, help="Maximise the SSGPR marginal likelihood (seeded restarts).")
@click.option("--holdout", type=_finite(0.05, 0.9), default=0.3, show_default=True,
              help="Time-blocked hold-out fraction (the last part of each flight).")
@click.option("--apply", "apply_path", type=click.Path(exists=True, path_type=Path), default=None, callback=_model_file,
              help="Evaluate this saved model on SRC instead of fitting.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="model.json")
@click.option("--png", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="PNG report.")
@click.option("--rerun", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="Add prediction vs measurement to this Rerun .rrd.")
@align_option
@source_options
@common
def fit_cmd(srcs: tuple[Path, ...], target: str, model: str, features: str, n_features: int, optimize: bool,
            holdout: float, apply_path: Path | None, seed: int, output: Path | None, png: Path | None,
            rerun: Path | None, align: str | float, vehicle: Path | None, gyro_scale: float | None,
            accel_scale: float | None, mapping: dict[str, str], segment: int | None, as_json: bool) -> None:
    """Fit (or --apply) an acceleration / angular-acceleration disturbance model, validated on held-out data."""
    from qlog.app.modelling import apply, fit
    from qlog.app.render import fit_text
    from qlog.vehicle import load_vehicle
    veh = load_vehicle(vehicle) if vehicle is not None else None
    flights = [_load(s, vehicle, gyro_scale, accel_scale, mapping, segment) for s in srcs]
    if apply_path is not None:
        result = apply(apply_path, flights, veh)
    else:
        names = [f.strip() for f in features.split(",") if f.strip()]
        try:
            result = fit(flights, veh, target=target, model=model, features=names, n_features=n_features,
                         optimize=optimize, holdout=holdout, out=output, png=png, rerun=rerun, seed=seed)
        except ValueError as e:
            raise click.UsageError(str(e)) from e
    _emit(click.get_current_context(), result, fit_text, as_json)


@main.command("export", epilog=f"\b\nExample:\n  {EXAMPLES['export']}")
@click.argument("model", type=click.Path(exists=True, path_type=Path), callback=_model_file)
@click.option("--c", "c_dir", type=click.Path(path_type=Path), required=True,
              callback=_output(folder=True), help="Folder for the C99 sources, header and golden test.")
@click.option("--prefix", default="qlog_model", show_default=True, help="C identifier prefix.")
@common
def export_cmd(model: Path, c_dir: Path, prefix: str, as_json: bool) -> None:
    """Export a fitted model.json as dependency-free C99 for onboard use."""
    from qlog.app.modelling import export_model
    result = export_model(model, c_dir, prefix)
    _emit(click.get_current_context(), result,
          lambda d: f"wrote {len(d['files'])} files for {d['target'].get('name', 'the model')}: "
                    + ", ".join(d["files"]), as_json)


@main.command("gap", epilog=f"\b\nExample:\n  {EXAMPLES['gap']}")
@click.argument("srcs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--max-effects", type=click.IntRange(0, 10), default=3, show_default=True)
@click.option("--holdout", type=_finite(0.1, 0.6), default=0.3, show_default=True,
              help="Share of the flight held out (time blocks).")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, callback=_output(folder=True),
              help="Folder for vehicle.fitted.toml (and PNGs).")
@click.option("--png", is_flag=True, help="Write residual, open-loop drift and ladder figures into -o.")
@click.option("--rerun", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="Add the residuals before/after and the named effects to this Rerun .rrd.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@align_option
@source_options
@common
def gap_cmd(srcs: tuple[Path, ...], max_effects: int, holdout: float, output: Path | None, png: bool,
            rerun: Path | None, seed: int, align: str | float, vehicle: Path | None, gyro_scale: float | None,
            accel_scale: float | None, mapping: dict[str, str], segment: int | None, as_json: bool) -> None:
    """What is my simulator missing? Name the missing physical effect, fit it, show the gap shrink on held-out data."""
    from qlog.app.modelling import gap
    from qlog.app.render import gap_text
    from qlog.vehicle import load_vehicle
    if vehicle is None:
        raise click.UsageError("qlog gap needs --vehicle (the nominal model)")
    if png and output is None:
        raise click.UsageError("--png needs -o OUTDIR")
    veh = load_vehicle(vehicle)
    flight = _load(srcs if len(srcs) > 1 else srcs[0], vehicle, gyro_scale, accel_scale, mapping, segment, align)
    result = gap(flight, veh, max_effects=max_effects, holdout=holdout, out_dir=output, png=png, rerun=rerun,
                 seed=seed)
    _emit(click.get_current_context(), result, gap_text, as_json)


@main.command("view", epilog=f"\b\nExample:\n  {EXAMPLES['view']}\n  rerun hover.rrd   # open it in the viewer")
@click.argument("src", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, callback=_output(),
              help="Output .rrd (default: SRC name + .rrd in the current folder).")
@click.option("--spawn", is_flag=True, help="Also open the Rerun viewer.")
@click.option("--web", is_flag=True, help="Also serve the web viewer on localhost (until Ctrl-C).")
@source_options
@common
def view_cmd(src: Path, output: Path | None, spawn: bool, web: bool, vehicle: Path | None,
             gyro_scale: float | None, accel_scale: float | None, mapping: dict[str, str], segment: int | None,
             as_json: bool) -> None:
    """Write the flight as a Rerun recording: 3D pose, rotors, path, time series, with a layout."""
    from qlog.app.render import view_text
    from qlog.viz.rerun_log import view_flight
    out = output if output is not None else Path(src.stem + ".rrd")
    if output is None:
        from qlog.atomic import check_output
        check_output(out)
    flight = _load(src, vehicle, gyro_scale, accel_scale, mapping, segment)
    result = view_flight(flight, out, vehicle=vehicle, spawn=spawn, web=web)
    _emit(click.get_current_context(), result, view_text, as_json)
    if web:
        import time

        click.echo(f"serving the web viewer at {result.get('web_url')}; Ctrl-C to stop", err=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass


@main.command("demo", epilog=f"\b\nExample:\n  {EXAMPLES['demo']}")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=Path("demo_out"),
              show_default=True, callback=_output(folder=True), help="Folder for everything the demo makes.")
@click.option("--samples", type=click.Path(file_okay=False, exists=True, path_type=Path), default=None,
              help="Sample-log folder (default: the bundled sample_logs/).")
@common
def demo_cmd(output: Path, samples: Path | None, as_json: bool) -> None:
    """Run the main job end to end on the bundled sample logs."""
    from qlog.app.demo import run_demo
    from qlog.app.render import demo_text
    result = run_demo(output, samples)
    _emit(click.get_current_context(), result, demo_text, as_json)


if __name__ == "__main__":  # pragma: no cover
    main()
