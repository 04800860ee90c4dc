"""The monitor's configuration: enable conditions, windows, maturation, specification.

Every number a calibration engineer sets lives here, with its unit; the configuration is
stored in the model file with the thresholds calibrated for it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from o2diag.conventions import TAU_NOMINAL
from o2diag.exceptions import ParameterError

__all__ = ["ANSWER_TIMINGS", "DECISIONS", "RULES", "MonitorConfig", "load_profile",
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
        if not (self.must_pass_delay < self.must_detect_delay
                and 1 <= self.must_pass_factor < self.must_detect_factor):
            raise ParameterError("must-pass severities must lie below the must-detect ones")
        for name in ("event_raster", "event_window", "min_cut", "tau_nominal", "model_stretch",
                     "settle", "min_span", "model_mismatch_limit", "asymmetry_band",
                     "asymmetry_block", "active_min_step", "active_min_hold", "active_steady"):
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
