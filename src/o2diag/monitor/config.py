"""The monitor's configuration: enable conditions, windows, maturation, specification, and
the method's own numbers.

Every number a calibration engineer sets lives in :class:`MonitorConfig`, with its unit and
its default's origin; a profile (:func:`load_profile`) sets any of them, and the configuration
is stored in the model file with the thresholds calibrated for it. The module's constants
below it are the method's own numbers, the same for every car and sensor (statistics, the
fits' bounds and scales, search grids, regulatory IUMPR conditions): no other module of
:mod:`o2diag.monitor` holds a numeric literal beyond 0, ±1, 2, 3, 4, 10, 100, 1000, ½ and
round-off guards (``tests/test_constants.py`` checks).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.conventions import TAU_NOMINAL
from o2diag.exceptions import ParameterError

__all__ = ["ANSWER_TIMINGS", "DECISIONS", "DEFAULT", "RULES", "MonitorConfig", "load_profile",
           "window_samples"]

#: Decision rules: ``transitions`` (the sensor's dead time and time constant at each
#: fuel cut-off entry and exit, per direction), ``thesis`` (eq. 5.4 on windows of steady
#: closed-loop operation, as the thesis wrote it), ``residual_events`` (eq. 5.4 on residual
#: windows that follow each λ event), ``model`` (the fault parameters ΔT and k estimated through
#: the healthy-sensor model on every stretch of the trip, per direction), ``combined`` (per
#: direction, the fuel cut-off answers where they decide, the model-based estimates elsewhere;
#: the default).
RULES = ("transitions", "thesis", "residual_events", "model", "active", "combined")
#: How each fuel cut-off answer is timed: ``least_squares`` (every sample of the answer, through
#: the logger's sample-and-hold and interpolation; a standard error per answer) or
#: ``crossings`` (the two level crossings alone).
ANSWER_TIMINGS = ("least_squares", "crossings")
#: How the ``transitions`` rule turns a trip's answers into a decision per direction:
#: ``m_of_n`` (``maturation_failing`` of the last ``maturation_last`` answers fail) or
#: ``sequential`` (a sequential test of the running median of the answers, as the ``model``
#: rule decides: a trip with two clear answers decides, one with ten ambiguous ones does not).
DECISIONS = ("m_of_n", "sequential")


@dataclass(frozen=True)
class MonitorConfig:
    """Configuration of the sensor monitor.

    Attributes
    ----------
    rule : one of :data:`RULES`
    decision : one of :data:`DECISIONS`, for the ``transitions`` rule
    window : residual window length N in samples of T_s (thesis: 50) [samples]
    event_raster : raster on which fuel cut-off answers are timed [s]
    event_window : longest answer looked for after a fuel cut-off edge [s]
    min_cut : shortest fuel cut-off with an evaluable entry and exit [s]
    levels : crossing levels, fractions of the way in φ = 1/λ [-]
    answer_timing : one of :data:`ANSWER_TIMINGS`
    answer_pre : samples this long before a cut-off edge enter an answer's fit [s]
    settle : before an entry, this long without cut-off; after an exit, the reading's level is
        its median from ``settle`` to ``settle`` + 1 s [s]
    min_span : smallest change of φ = 1/λ from an answer's start to its end (a reading
        clamped close to λ 1 shows less) [-]
    maturation_failing, maturation_last : a direction fails when ``maturation_failing`` of
        its last ``maturation_last`` windows fail; it passes when ``maturation_last``
        windows were evaluated without that [-]
    coolant_min : enable only with the coolant at least this warm (when logged) [°C]
    tau_nominal : nominal time constant of the installed sensor, τ_nom (DESIGN.md §1) [s]
    must_pass_delay, must_pass_factor : aged within specification, ΔT and k [s], [-]
    must_detect_delay, must_detect_factor : threshold parts, ΔT and k [s], [-]
    false_alarm : per-trip false-alarm probability the thresholds are set for [-]
    miss_probability : per direction, the probability that a sequential test (``model``
        rule) passes a must-detect sensor [-]
    range_margin : relative margin on the training data's ranges [-]
    mixture_bias_limit : median residual above which a mixture fault (injector, MAF, leak:
        not the sensor) is noted [-]
    stuck_std : λ standard deviation below which a running engine's reading is stuck [-]
    implausible_offset : a reading this far from the logged set point (twice this where no set
        point is logged), on most of a trip's closed-loop samples while the λ controller makes
        no correction, is one the loop cannot make: implausible [-]
    neutral_band : a λ controller factor within 1 ± this makes no correction [-]
    follow_correlation : with a model whose held-out fit reaches ``model_min_fit``, a reading
        whose fast part correlates with λ̂'s by less than this at every lag up to 2 s does
        not follow the engine's fuelling: implausible [-]
    model_stretch : length of the stretches the ``model`` rule estimates ΔT and k on [s]
    model_min_samples : fewest informative samples behind a stretch's estimate [-]
    sequential_min_windows : fewest windows (answers, stretches) per direction before a
        sequential test decides [-]
    model_min_fit : the ``model`` rule decides only with a model whose closed-loop fit on its
        held-out test blocks reaches this [%]
    model_detrend : the moving mean of λ − λ̂ over this long is removed before ΔT and k are
        estimated (the model's slow mixture error, which no sensor dynamics explain) [s]
    model_mismatch_limit : samples where the reading lies further than this outside the range
        λ̂ took over the longest fault tried (and that span after them) take no part in the
        estimates: no delay or lag of λ̂ makes them, the model is off there (``inf``: keep
        every sample) [-]
    asymmetry_band : the rise-share test (:mod:`o2diag.monitor.asymmetry`) counts the
        reading's steps where the set point lies within this of λ 1 and the reading within
        this of the set point (closed-loop control near stoichiometry) [-]
    asymmetry_block : closed-loop time per block of the rise-share test [s]
    asymmetry_share : the rise-share test's share of the per-trip false-alarm target; the
        directional rules' tests take the rest (0: the test is off) [-]
    active_min_step : smallest step of the logged λ set point that is an active test's edge
        (:func:`~o2diag.monitor.active.set_point_steps`) [-]
    active_min_hold : the set point holds each level this long around such an edge [s]
    active_ramp : longest the logged set point takes from one level to the other [s]
    active_steady : an answer to a set-point step counts where the air charge and the engine
        speed span at most this share of their mean over it (a held operating point) [-]
    running_speed : the engine runs above this speed (cranking turns at 150–300 rpm; the
        implausibility checks and the rise-share test count running samples only) [rpm]
    coolant_margin : how much colder than the training data the model-based estimates still
        run [°C]
    lean_clamp_min : a reading held at its largest value above this λ is at the ECU's lean
        clamp (production ECUs clamp at 1.2–2; no residual there) [-]
    lambda_step : a move of λ̂ by more than this within ``lambda_step_time`` is a λ event
        whose residual window the ``residual_events`` rule evaluates [-]
    lambda_step_time : see ``lambda_step`` [s]
    tail_floor_delay, tail_floor_factor : smallest spread of the healthy answers' e [s] and
        f [-] the m-of-n thresholds assume (a few identical answers do not make a zero-width
        tail)
    spread_floor_delay, spread_floor_factor : smallest within-trip spread of e [s] and f [-]
        the sequential tests and the isolation assume
    residual_floor_mean, residual_floor_log_std : smallest spread of the healthy windows'
        μ_r [-] and log σ_r [-] the ``thesis`` and ``residual_events`` thresholds assume
    detect_margin : where a must-detect sensor's statistic lies less than this multiple of the
        must-pass one's above the healthy answer, the sequential test assumes this multiple
        (and says so) [-]
    outside_note_share : a diagnosis notes operation outside the training ranges beyond this
        share of the modelled samples [-]
    capable_share : a direction whose must-detect copies (``calibrate --inject``) the
        calibrated rule finds in less than this share is not capable: a pass there is no
        evidence, and ``diagnose`` says ``not_evaluated`` for it (OBD monitors are shown to
        detect their must-detect parts before they may report a pass) [-]
    bootstrap : resamples behind the isolation confidence [-]
    random_state : seed of the bootstrap
    """

    rule: str = "combined"
    decision: str = "sequential"
    window: int = 50
    event_raster: float = 0.02
    event_window: float = 5.0
    min_cut: float = 1.5
    levels: tuple[float, float] = (0.2, 0.8)
    answer_timing: str = "least_squares"
    answer_pre: float = 1.0
    settle: float = 2.0
    min_span: float = 0.25
    maturation_failing: int = 3
    maturation_last: int = 4
    coolant_min: float = 60.0
    tau_nominal: float = TAU_NOMINAL
    must_pass_delay: float = 0.05
    must_pass_factor: float = 1.5
    must_detect_delay: float = 0.30
    must_detect_factor: float = 3.0
    false_alarm: float = 1e-3
    miss_probability: float = 0.05
    range_margin: float = 0.05
    mixture_bias_limit: float = 0.03
    stuck_std: float = 1e-4
    implausible_offset: float = 0.15
    neutral_band: float = 0.02
    follow_correlation: float = 0.1
    model_stretch: float = 120.0
    model_min_samples: int = 20
    sequential_min_windows: int = 2
    model_detrend: float = 5.0
    model_mismatch_limit: float = 0.05
    model_min_fit: float = 50.0
    asymmetry_band: float = 0.1
    asymmetry_block: float = 20.0
    asymmetry_share: float = 0.1
    active_min_step: float = 0.02
    active_min_hold: float = 0.5
    active_ramp: float = 0.3
    active_steady: float = 0.25
    running_speed: float = 400.0
    coolant_margin: float = 5.0
    lean_clamp_min: float = 1.2
    lambda_step: float = 0.03
    lambda_step_time: float = 0.5
    tail_floor_delay: float = 0.005
    tail_floor_factor: float = 0.02
    spread_floor_delay: float = 0.01
    spread_floor_factor: float = 0.05
    residual_floor_mean: float = 1e-4
    residual_floor_log_std: float = 0.02
    detect_margin: float = 1.2
    outside_note_share: float = 0.1
    capable_share: float = 0.9
    bootstrap: int = 200
    random_state: int = 0

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ParameterError(f"monitor rule {self.rule!r}; expected one of "
                                 f"{', '.join(RULES)}")
        if self.decision not in DECISIONS:
            raise ParameterError(f"decision {self.decision!r}; expected one of "
                                 f"{', '.join(DECISIONS)}")
        if self.answer_timing not in ANSWER_TIMINGS:
            raise ParameterError(f"answer timing {self.answer_timing!r}; expected one of "
                                 f"{', '.join(ANSWER_TIMINGS)}")
        if self.window < 5:
            raise ParameterError(f"window {self.window} samples must be at least 5")
        if not 1 <= self.maturation_failing <= self.maturation_last <= 16:
            raise ParameterError(f"maturation {self.maturation_failing} of "
                                 f"{self.maturation_last}: need 1 ≤ m ≤ n ≤ 16")
        if not 0 < self.miss_probability < 0.5:
            raise ParameterError(f"miss probability {self.miss_probability} must be within "
                                 "(0, 0.5)")
        if not 0 < self.false_alarm < 0.5:
            raise ParameterError(f"false-alarm probability {self.false_alarm} must be "
                                 "within (0, 0.5)")
        if not 0 <= self.asymmetry_share < 1:
            raise ParameterError(f"asymmetry_share {self.asymmetry_share} must be within "
                                 "[0, 1)")
        if not 0 < self.levels[0] < self.levels[1] < 1:
            raise ParameterError(f"levels {self.levels} must be 0 < a < b < 1")
        if not self.detect_margin > 1:
            raise ParameterError(f"detect_margin {self.detect_margin} must exceed 1")
        if not (self.must_pass_delay < self.must_detect_delay
                and 1 <= self.must_pass_factor < self.must_detect_factor):
            raise ParameterError("must-pass severities must lie below the must-detect ones")
        for name in ("event_raster", "event_window", "min_cut", "tau_nominal", "model_stretch",
                     "settle", "min_span", "model_mismatch_limit", "asymmetry_band",
                     "asymmetry_block", "active_min_step", "active_min_hold", "active_steady",
                     "running_speed", "lean_clamp_min", "lambda_step", "lambda_step_time",
                     "tail_floor_delay", "tail_floor_factor", "spread_floor_delay",
                     "spread_floor_factor", "residual_floor_mean", "residual_floor_log_std"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} = {getattr(self, name)} must be positive")

    @property
    def directional_false_alarm(self) -> float:
        """The per-trip false-alarm probability the directional rules' tests are set for:
        the target less the rise-share test's share [-]."""
        return self.false_alarm * (1.0 - self.asymmetry_share)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        d = asdict(self)
        d["levels"] = list(self.levels)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MonitorConfig:
        """Inverse of :meth:`to_dict`; unknown keys are refused.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"unknown monitor setting(s) {unknown}")
        d = dict(data)
        if "levels" in d:
            d["levels"] = tuple(float(x) for x in d["levels"])
        return cls(**d)


def load_profile(path: Any) -> MonitorConfig:
    """A monitor profile from TOML: the ``[monitor]`` table (or the file's top level) holds
    any :class:`MonitorConfig` field; the others keep their defaults (an LSU-class sensor on a
    gasoline engine: τ_nom 0.075 s, the OBD grey zone ΔT 0.05–0.30 s and k 1.5–3).

    Parameters
    ----------
    path : path-like
        The TOML file.

    Examples
    --------
    A profile for a slower sensor and a stricter false-alarm target::

        [monitor]
        tau_nominal = 0.12
        false_alarm = 1e-4
    """
    import tomllib
    from pathlib import Path

    file = Path(path)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ParameterError(f"{file}: cannot read the monitor profile ({exc.strerror})"
                             ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{file}: not TOML ({exc})") from None
    table = data.get("monitor", data)
    if not isinstance(table, dict):
        raise ParameterError(f"{file}: [monitor] must be a table of settings")
    try:
        return MonitorConfig.from_dict(table)
    except (TypeError, ValueError, ParameterError) as exc:
        raise ParameterError(f"{file}: {exc}") from None


def window_samples(text: str | int, raster: float) -> int:
    """A window length given in samples (``"50"``) or seconds (``"5s"``), in samples of T_s.

    Parameters
    ----------
    text : str or int
        The length.
    raster : float
        T_s. [s]

    Examples
    --------
    >>> window_samples("5s", 0.1), window_samples("50", 0.1), window_samples(30, 0.1)
    (50, 50, 30)
    """
    if isinstance(text, int):
        return text
    value = text.strip().lower()
    try:
        if value.endswith("s"):
            return max(1, round(float(value[:-1]) / raster))
        return int(value)
    except ValueError:
        raise ParameterError(f"window {text!r} must read like 50 (samples) or 5s (seconds)"
                             ) from None


#: The defaults: what a function of the monitor called without a configuration uses.
DEFAULT = MonitorConfig()

# -- The method's own numbers: the same for every car, sensor and logger. -----------------

# statistics
#: Median absolute deviation to standard deviation of normal data, 1/Φ⁻¹(3/4) [-].
MAD_TO_SD = 1.4826
#: Standard error of a median of n normal values, times √n, in their standard deviations:
#: √(π/2) [-].
MEDIAN_SE = 1.2533
#: 6 in the alpha-spending weights 6/(π² j²), which sum to one over j ≥ 1 [-].
BASEL_SCALE = 6.0
#: Variance of a uniform rounding error of step q is q² / this [-].
ROUNDING_VARIANCE_DIVISOR = 12.0
#: Confidence of the interval a detection or false-alarm rate is given with [-].
CONFIDENCE = 0.95
#: Bins of the isolation confidence in the evaluation's reliability table [-].
CONFIDENCE_BINS = (0.0, 0.5, 0.8, 0.95, 1.0 + 1e-9)
#: A robust tail's threshold is searched up to this many scales beyond its centre [-].
TAIL_SPAN = 12
#: Bisection steps of a tail's threshold and of the per-window failure probability [-].
TAIL_BISECTIONS = 80
WINDOW_BISECTIONS = 60
#: Shares of the m-of-n budget split between e and f that are tried: start, stop, count [-].
SHARE_GRID = (0.1, 0.9, 17)
#: Quantile of the injected must-detect copies' trip medians that sets the detect level, and
#: of the must-pass copies' that sets the pass level [-].
DETECT_QUANTILE = 0.25
PASS_QUANTILE = 0.75
#: A must-detect sensor's f lies at least this above the must-pass factor [-].
DETECT_ABOVE_PASS = 0.1
#: Significance at which held-out false alarms show the model-based estimates unfit to
#: supplement the cut-off answers [-].
HELD_OUT_LEVEL = 0.05
#: Folds of the calibration's held-out check [-].
FOLDS = 5
#: Share of the sequential tests' budget spent over the calibration's looks; the rest goes
#: to later looks as 6/(π² j²) [-].
BEYOND_SHARE = 0.1

# the healthy reference
#: Fewest evaluable answers per direction for a healthy reference [-].
REFERENCE_MIN_EVENTS = 5
#: Fewest answers, and least relative spread of 1000 / engine speed, for a line in engine
#: speed instead of a constant [-].
LINE_MIN_EVENTS = 8
LINE_MIN_SPREAD = 0.05
#: Answers are judged within the reference's speed range widened by this share [-].
SPEED_MARGIN = 0.1

# timing the answers
#: A log whose step exceeds this many rasters is coarser than the raster [-].
COARSE_LOG = 1.5
#: Fewest samples of an answer's fit, of a cut-off answer and of an active run [-].
ANSWER_FIT_MIN_SAMPLES = 6
ACTIVE_MIN_SAMPLES = 8
#: Lower bound of a fitted time constant [s], and of the span its upper bound allows [s].
LEAST_TAU_BOUND = 1e-3
LEAST_TAU_SPAN = 0.01
#: Smallest time constant an answer's fit starts from [s].
LEAST_TAU_START = 0.01
#: A fitted lag at or below this is its fit's bound (1 ms), not a resolved answer [s].
LEAST_TAU = 2e-3
#: Bounds of the level before an entry in φ [-], and of the level an exit heads for, as
#: shares of where the reading settles (the purge and the controller's first steps move it)
#: [-].
ENTRY_LEVEL_RANGE = (0.05, 3.0)
EXIT_LEVEL_RANGE = (0.9, 1.15)
#: Scales of (T_d [s], τ [s], level [-]) and the finite-difference step of a cut-off answer's
#: fit, and its most evaluations [-].
ANSWER_FIT_SCALE = (0.05, 0.05, 0.1)
ANSWER_FIT_DIFF_STEP = 1e-4
ANSWER_FIT_EVALUATIONS = 200
#: An exit's answer is fitted up to this share of its way, plus three time constants of at
#: least ``EXIT_LEAST_TAU`` [-], [s].
EXIT_FIT_REACH = 0.9
EXIT_LEAST_TAU = 0.05
#: An exit's fit starts where the reading stood within this share of the way from its lean
#: limit [-].
LEAN_NEAR = 0.05
#: Refresh detection: a move of the logged λ beyond this over two steps [-], and the least
#: share of refreshed frames (at most one in four frames refreshed is not told apart) [-].
REFRESH_MOVE = 0.02
REFRESH_LEAST_SHARE = 0.25

# active tests
#: A set point still within this share of the smallest step is at its level [-].
STEP_TOLERANCE = 0.25
#: A step's fitted size lies within these multiples of the set point's step [-].
STEP_SIZE_RANGE = (0.25, 2.0)
#: Scales of the joint fit's level [-] and of each edge's (T_d [s], τ [s], size [-]).
STEP_FIT_SCALE_LEVEL = 0.01
STEP_FIT_SCALE = (0.05, 0.05, 0.01)
#: Where a step's reading has not crossed its levels, its fit starts from these shares of
#: the hold for T_d and τ [-].
STEP_START = (0.25, 0.15)
#: Shortest hold a step's fit allows [s].
LEAST_HOLD = 1e-3
#: The λ controller must be in closed loop this long before an edge, and on this share of
#: the answer [s], [-].
ACTIVE_CLOSED_BEFORE = 0.3
ACTIVE_CLOSED_SHARE = 0.9
#: Samples this long before an active test's first edge enter its fit [s].
ACTIVE_PRE = 0.3
#: Consecutive set-point steps at most this far apart belong to one test [s].
ACTIVE_HOLD_MAX = 5.0
#: Most switches a test plan proposes [-].
MOST_SWITCHES = 40

# the rise-share test
#: Fewest moving steps a block needs to count, and a trip to be judged [-].
MIN_BLOCK_STEPS = 20
MIN_TRIP_STEPS = 200

# the model-based estimates
#: Share of a stretch's samples whose |dλ̂/dt| is below a move (the default ``min_rate``) [-].
MOVING_QUANTILE = 0.75
#: Extra dead times tried [s]: 0 … 1 s by 20 ms.
DELAY_GRID: NDArray[np.float64] = np.round(np.arange(0.0, 1.0001, 0.02), 4).astype(np.float64)
#: Time-constant factors tried [-]: 1 … 3 by 0.1, then … 8 by 0.25.
FACTOR_GRID: NDArray[np.float64] = np.round(np.concatenate([np.arange(1.0, 3.0, 0.1),
                                                            np.arange(3.0, 8.01, 0.25)]),
                                            4).astype(np.float64)
#: A λ̂ step is looked for again this many horizons after one [-].
LAMBDA_STEP_GAP = 5

# plausibility
#: Share of a trip's closed-loop samples on which a reading must sit far from its set point,
#: with the controller neutral, to be one the loop cannot make, and the fewest such samples
#: [-].
OFF_SHARE = 0.9
OFF_SAMPLES = 100
#: Longest lag at which a reading is searched for λ̂'s moves (a delayed sensor follows late)
#: [s]; fewest modelled samples behind the check [-]; λ̂ must move at least this much
#: (standard deviation of its fast part) [-]; the fast parts are clipped at this many robust
#: standard deviations of their own stretch before they are correlated [-].
FOLLOW_LAG = 2.0
FOLLOW_SAMPLES = 300
FOLLOW_MOVES = 0.005
FOLLOW_CLIP = 3.0

# in-use monitor performance (IUMPR): the general denominator's conditions, CARB 13 CCR
# 1968.2 (d)(4.3.2) as commonly cited (o2diag.monitor.iumpr)
#: Trip duration [s], ambient temperature [°C] and pressure (2440 m altitude) [hPa].
IUMPR_MIN_DURATION = 600.0
IUMPR_MIN_AMBIENT_TEMPERATURE = -7.0
IUMPR_MIN_AMBIENT_PRESSURE = 750.0
#: Vehicle speed counted as driving [km/h] and the cumulative time at or above it [s].
IUMPR_SPEED = 40.0
IUMPR_MIN_SPEED_TIME = 300.0
#: Vehicle speed counted as idle [km/h] and the continuous idle needed [s].
IUMPR_IDLE_SPEED = 1.6
IUMPR_MIN_IDLE = 30.0
#: The required ratio (CARB 0.336; EU 0.1) [-].
IUMPR_MINIMUM_RATIO = 0.336
