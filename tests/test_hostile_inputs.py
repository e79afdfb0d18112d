"""The hostile-input corpus: bad numbers in every section, bad CSV references, bad recipe files, FMU
parameters that would wrap, budgets exceeded, and `cosim analyze` with an unstable Q.

Every refused case must: exit 2; print exactly one line on stderr that names the recipe (or CSV) file
and the key, line or column at fault; print no traceback; run no trial (refused up front); and touch
nothing outside the run folder.  The accepted cases sit on the boundaries, so that no check can be
over-eager without a test failing.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from hostile import TreeGuard, assert_ok, assert_one_line, assert_refused, cli
from test_fmi3_arrays import array_fmu  # noqa: F401  (the FMI 3 array plant, built from C)

NAN, INF = "nan", "inf"

# A small, fast recipe on the lti plant (Norrlöf's Example 1), section by section as TOML literals.
BASE = {
    "run": {"trials": "2"},
    "plant": {"fmu": '"lti"', "ilc_enters": '"input"'},
    "reference": {"samples": "101", "kind": '"point_to_point"', "positions": "[0.0, 1.0, 0.0]", "start": "0.5",
                  "move_time": "3.0", "dwell": "2.0"},
    "learner": {"kind": '"heuristic"', "kappa": "1.0", "delta": "1"},
    "log": {"rerun": "false", "plot": "false"},
}
TF_MODEL = {"kind": '"tf"', "num": "[0.0, 0.09516]", "den": "[1.0, -0.9048]"}


def recipe_text(changes: dict) -> str:
    """BASE with ``changes`` ({section: {key: literal, or None to delete}} or {section: None}) applied."""
    sections = {name: dict(keys) for name, keys in BASE.items()}
    for section, keys in changes.items():
        if keys is None:
            sections.pop(section, None)
            continue
        table = sections.setdefault(section, {})
        if keys.pop("__replace__", False):
            table.clear()
        for key, literal in keys.items():
            if literal is None:
                table.pop(key, None)
            else:
                table[key] = literal
    out = []
    for name, keys in sections.items():
        out.append(f"[{name}]")
        out += [f"{key} = {literal}" for key, literal in keys.items()]
    return "\n".join(out) + "\n"


def learner(kind: str, **keys) -> dict:
    return {"learner": {"__replace__": True, "kind": f'"{kind}"', **keys}}


def with_model(changes: dict, **model) -> dict:
    return {**changes, "model": {"__replace__": True, **(model or TF_MODEL)}}


# (id, changes, regex the one line must match besides the file name)
BAD_NUMBERS = [
    # [run]
    ("trials-zero", {"run": {"trials": "0"}}, r"\[run\] trials: expected a value >= 1 but was 0"),
    ("trials-negative", {"run": {"trials": "-3"}}, r"\[run\] trials: expected a value >= 1"),
    ("trials-float", {"run": {"trials": "2.5"}}, r"\[run\] trials: expected a whole number but was 2.5"),
    ("trials-nan", {"run": {"trials": NAN}}, r"\[run\] trials: expected a whole number but was nan"),
    ("trials-beyond-64-bit", {"run": {"trials": "99999999999999999999"}}, r"\[run\] trials: .*64 bits"),
    ("seed-negative", {"run": {"seed": "-1"}}, r"\[run\] seed: expected a value >= 0"),
    ("seed-nan", {"run": {"seed": NAN}}, r"\[run\] seed: expected a whole number"),
    ("seed-huge", {"run": {"seed": "18446744073709551616"}}, r"\[run\] seed: .*64 bits"),
    ("divergence-nan", {"run": {"divergence_factor": NAN}}, r"\[run\] divergence_factor: expected a finite number but was nan"),
    ("divergence-one", {"run": {"divergence_factor": "1.0"}}, r"\[run\] divergence_factor: expected a value > 1"),
    ("divergence-minus-inf", {"run": {"divergence_factor": "-inf"}}, r"\[run\] divergence_factor: expected a value > 1"),
    ("tolerance-nan", {"run": {"tolerance": NAN}}, r"\[run\] tolerance: expected a finite number but was nan"),
    ("tolerance-inf", {"run": {"tolerance": INF}}, r"\[run\] tolerance: expected a finite number but was inf"),
    ("tolerance-negative", {"run": {"tolerance": "-1e-3"}}, r"\[run\] tolerance: expected a value >= 0"),
    ("tolerance-huge-int", {"run": {"tolerance": "1" + "0" * 400}}, r"\[run\] tolerance: expected a finite number"),
    # [plant]
    ("step-zero", {"plant": {"step": "0.0"}}, r"\[plant\] step: expected a value > 0"),
    ("step-negative", {"plant": {"step": "-0.1"}}, r"\[plant\] step: expected a value > 0"),
    ("step-nan", {"plant": {"step": NAN}}, r"\[plant\] step: expected a finite number but was nan"),
    ("step-inf", {"plant": {"step": INF}}, r"\[plant\] step: expected a finite number but was inf"),
    ("step-minus-inf", {"plant": {"step": "-inf"}}, r"\[plant\] step: expected a finite number"),
    ("step-tiny-duration", {"plant": {"step": "1e-300"}, "reference": {"samples": None, "duration": "2.0"}},
     r"\[reference\] duration: 2 s at the step h = 1e-300 s gives 2e\+300 samples: expected at most 1e\+08"),
    ("step-string", {"plant": {"step": '"0.1"'}}, r"\[plant\] step: expected a number but was the string '0.1'"),
    ("fmi-version-4", {"plant": {"fmi_version": "4"}}, r"\[plant\] fmi_version: expected a value <= 3"),
    ("fmi-version-nan", {"plant": {"fmi_version": NAN}}, r"\[plant\] fmi_version: expected a whole number"),
    ("ilc-input-number", {"plant": {"ilc_input": "[1.0]"}}, r"\[plant\] ilc_input\[0\]: expected a string"),
    ("measured-nul", {"plant": {"measured": '["y\\u0000"]'}}, r"\[plant\] measured\[0\]: expected a string without NUL"),
    ("fmu-nul", {"plant": {"fmu": '"lti\\u0000.fmu"'}}, r"\[plant\] fmu: expected a string without NUL"),
    ("units-number", {"plant": {"units": "{ y = 1.0 }"}}, r"\[plant\] units.y: expected a string but was 1.0"),
    # [reference]
    ("samples-zero", {"reference": {"samples": "0"}}, r"\[reference\] samples: expected a value >= 2"),
    ("samples-one", {"reference": {"samples": "1"}}, r"\[reference\] samples: expected a value >= 2 but was 1"),
    ("samples-negative", {"reference": {"samples": "-100"}}, r"\[reference\] samples: expected a value >= 2"),
    ("samples-too-many", {"reference": {"samples": "100000001"}}, r"\[reference\] samples: expected a value <= 100000000 but was 100000001"),
    ("samples-huge", {"reference": {"samples": "1000000000000"}}, r"\[reference\] samples: expected a value <= 100000000 but was 1000000000000"),
    ("samples-float", {"reference": {"samples": "100.0"}}, r"\[reference\] samples: expected a whole number"),
    ("samples-nan", {"reference": {"samples": NAN}}, r"\[reference\] samples: expected a whole number"),
    ("duration-zero", {"reference": {"samples": None, "duration": "0.0"}}, r"\[reference\] duration: expected a value > 0"),
    ("duration-not-a-multiple", {"reference": {"samples": None, "duration": "10.04"}},
     r"\[reference\] duration: 10.04 s is not a whole number of steps h = 0.1 s \(100.4 steps\): expected a multiple "
     r"of the step, such as 10 s or 10.1 s"),
    ("duration-half-step-over", {"reference": {"samples": None, "duration": "1.05"}},
     r"duration: 1.05 s is not a whole number of steps h = 0.1 s \(10.5 steps\).*such as 1 s or 1.1 s"),
    ("duration-negative", {"reference": {"samples": None, "duration": "-2.0"}}, r"\[reference\] duration: expected a value > 0"),
    ("duration-nan", {"reference": {"samples": None, "duration": NAN}}, r"\[reference\] duration: expected a finite number"),
    ("duration-inf", {"reference": {"samples": None, "duration": INF}}, r"\[reference\] duration: expected a finite number but was inf"),
    ("duration-huge", {"reference": {"samples": None, "duration": "1e300"}},
     r"\[reference\] duration: 1e\+300 s at the step h = 0.1 s gives 1e\+301 samples: expected at most"),
    ("duration-max-double", {"reference": {"samples": None, "duration": "1.7e308"}, "plant": {"step": "1e-10"}},
     r"\[reference\] duration: .* gives inf samples"),
    ("duration-below-step", {"reference": {"samples": None, "duration": "0.01"}},
     r"\[reference\] duration: 0.01 s at the step h = 0.1 s gives 1 sample: expected at least 2"),
    ("duration-too-long", {"reference": {"samples": None, "duration": "1e8"}},
     r"\[reference\] duration: 1e\+08 s .* gives 1e\+09 samples"),
    ("samples-and-duration", {"reference": {"duration": "2.0"}}, r"\[reference\]: expected exactly one of 'samples' or 'duration' but found both"),
    ("positions-nan", {"reference": {"positions": "[0.0, nan, 0.0]"}}, r"positions\[1\]: expected a finite number but was nan"),
    ("positions-inf", {"reference": {"positions": "[inf]"}}, r"positions\[0\]: expected a finite number but was inf"),
    ("positions-minus-inf", {"reference": {"positions": "[0.0, -inf]"}}, r"positions\[1\]: expected a finite number"),
    ("positions-text", {"reference": {"positions": '[0.0, "one"]'}}, r"positions\[1\]: expected a number but was the string 'one'"),
    ("positions-nested", {"reference": {"positions": "[[0.0]]"}}, r"positions\[0\]: expected a number but was a list"),
    ("positions-empty", {"reference": {"positions": "[]"}}, r"point_to_point: positions must hold at least one point"),
    ("positions-table", {"reference": {"positions": "{ a = 1 }"}}, r"positions: expected a list of numbers but was a table"),
    ("move-time-zero", {"reference": {"move_time": "0.0"}}, r"move_time: expected a value > 0"),
    ("move-time-nan", {"reference": {"move_time": NAN}}, r"move_time: expected a finite number"),
    ("move-time-inf", {"reference": {"move_time": INF}}, r"move_time: expected a finite number but was inf"),
    ("dwell-negative", {"reference": {"dwell": "-1.0"}}, r"dwell: expected a value >= 0"),
    ("dwell-nan", {"reference": {"dwell": NAN}}, r"dwell: expected a finite number"),
    ("start-inf", {"reference": {"start": INF}}, r"start: expected a finite number but was inf"),
    ("start-negative", {"reference": {"start": "-0.5"}}, r"start: expected a value >= 0"),
    ("kind-list", {"reference": {"kind": '["csv"]'}}, r"\[reference\] kind: expected a string .* but was a list of 1"),
    ("kind-number", {"reference": {"kind": "1"}}, r"\[reference\] kind: expected a string"),
    ("cosine-period-zero", {"reference": {"__replace__": True, "samples": "101", "kind": '"one_minus_cosine"',
                                          "period": "0.0"}}, r"period: expected a value > 0"),
    ("cosine-period-nan", {"reference": {"__replace__": True, "samples": "101", "kind": '"one_minus_cosine"',
                                         "period": NAN}}, r"period: expected a finite number"),
    ("cosine-amplitude-inf", {"reference": {"__replace__": True, "samples": "101", "kind": '"one_minus_cosine"',
                                            "amplitude": INF}}, r"amplitude: expected a finite number"),
    ("cosine-end-nan", {"reference": {"__replace__": True, "samples": "101", "kind": '"one_minus_cosine"',
                                      "end": NAN}}, r"end: expected a finite number"),
    ("steps-cutoff-zero", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                         "cutoff_hz": "0.0"}}, r"cutoff_hz: expected a value > 0"),
    ("steps-cutoff-past-nyquist", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                                 "cutoff_hz": "50.0"}}, r"filtered_steps: cutoff_hz must lie in \(0, 5\)"),
    ("steps-cutoff-ill-conditioned", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                                    "cutoff_hz": "1e-9", "order": "12"}},
     r"filtered_steps: cutoff_hz = 1e-09 Hz with order = 12: .*cannot be designed reliably"),
    ("steps-order-zero", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                        "order": "0"}}, r"order: expected a value >= 1"),
    ("steps-order-huge", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                        "order": "100000"}}, r"order: expected a value <= 20"),
    ("steps-times-nan", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                       "times": "[nan]"}}, r"times\[0\]: expected a finite number"),
    ("steps-heights-inf", {"reference": {"__replace__": True, "samples": "101", "kind": '"filtered_steps"',
                                         "heights": "[inf]"}}, r"heights\[0\]: expected a finite number"),
    ("channels-empty", {"reference": {"__replace__": True, "samples": "101", "channels": "[]"}},
     r"\[reference\] channels: expected a non-empty list of tables"),
    ("channels-nan-inside", {"reference": {"__replace__": True, "samples": "101",
                                           "channels": '[{ kind = "point_to_point", positions = [nan] }]'}},
     r"channels\[0\] \(point_to_point\) positions\[0\]: expected a finite number"),
    # [learner]
    ("kappa-nan", {"learner": {"kappa": NAN}}, r"\[learner\] \(heuristic\) kappa: expected a finite number but was nan"),
    ("kappa-inf", {"learner": {"kappa": INF}}, r"\[learner\] \(heuristic\) kappa: expected a finite number but was inf"),
    ("kappa-list-nan", {"learner": {"kappa": "[nan]"}}, r"kappa\[0\]: expected a finite number but was nan"),
    ("kappa-huge-int", {"learner": {"kappa": "1" + "0" * 320}}, r"kappa: expected a finite number but was ~1e\+320 \(beyond the largest double"),
    ("kappa-string", {"learner": {"kappa": '"1"'}}, r"kappa: expected a number or a list of numbers but was the string"),
    ("delta-negative", {"learner": {"delta": "-1"}}, r"delta: expected a value >= 0"),
    ("delta-huge", {"learner": {"delta": "1000000000"}}, r"delta: expected a value <= 100000000 but was 1000000000"),
    ("delta-float", {"learner": {"delta": "1.5"}}, r"delta: expected a whole number or a list of whole numbers"),
    ("delta-list-negative", {"learner": {"delta": "[-1]"}}, r"delta: expected a value >= 0"),
    ("q-cutoff-zero", {"learner": {"q_cutoff": "0.0"}}, r"q_cutoff: expected a value > 0"),
    ("q-cutoff-one", {"learner": {"q_cutoff": "1.0"}}, r"q_cutoff: expected a value < 1"),
    ("q-cutoff-nan", {"learner": {"q_cutoff": NAN}}, r"q_cutoff: expected a finite number"),
    ("q-cutoff-inf", {"learner": {"q_cutoff": INF}}, r"q_cutoff: expected a finite number"),
    ("q-unstable", {"learner": {"q_cutoff": "1e-12", "q_order": "12"}},
     r"\[learner\] \(heuristic\) q_cutoff = 1e-12, q_order = 12: .*cannot be designed reliably"),
    ("q-ill-conditioned", {"learner": {"q_cutoff": "1e-7", "q_order": "2"}}, r"q_cutoff = 1e-07, q_order = 2: .*ill-conditioned"),
    ("q-order-zero", {"learner": {"q_cutoff": "0.1", "q_order": "0"}}, r"q_order: expected a value >= 1"),
    ("q-order-huge", {"learner": {"q_cutoff": "0.1", "q_order": "1000"}}, r"q_order: expected a value <= 12"),
    ("u0-typo", {"learner": {"u0": '"ref"'}}, r"u0: expected one of 'zero', 'reference' but was the string 'ref' \(did you mean 'reference'\?\)"),
    ("learner-unknown-key", {"learner": {"kapa": "1.0"}}, r"unknown key 'kapa' \(did you mean 'kappa'\?\)"),
    ("inverse-h-b-nan", with_model(learner("inverse", h_b=NAN)), r"\(inverse\) h_b: expected a finite number"),
    ("inverse-h-b-one", with_model(learner("inverse", h_b="1.0")), r"\(inverse\) h_b: expected a value < 1"),
    ("inverse-q-unstable", with_model(learner("inverse", q_cutoff="1e-12", q_order="12")),
     r"\(inverse\) q_cutoff = 1e-12, q_order = 12"),
    ("quadratic-rho-nan", with_model(learner("quadratic", rho=NAN)), r"\(quadratic\) rho: expected a finite number"),
    ("quadratic-rho-negative", with_model(learner("quadratic", rho="-1.0")), r"\(quadratic\) rho: expected a value >= 0"),
    ("quadratic-lam-inf", with_model(learner("quadratic", lam=INF)), r"\(quadratic\) lam: expected a finite number"),
    ("quadratic-w-e-zero", with_model(learner("quadratic", w_e="0.0")), r"\(quadratic\) w_e: expected a value > 0"),
    ("noilc-q-zero", with_model(learner("noilc", q="0.0")), r"\(noilc\) q: expected a value > 0"),
    ("noilc-r-nan", with_model(learner("noilc", r="[nan]")), r"\(noilc\) r\[0\]: expected a finite number"),
    ("fnoilc-observer-r-zero", with_model(learner("fnoilc", observer_r="0.0")), r"\(fnoilc\) observer_r: expected a value > 0"),
    ("fnoilc-q-inf", with_model(learner("fnoilc", q=INF)), r"\(fnoilc\) q: expected a finite number"),
    ("forgetting-alpha-one", with_model(learner("forgetting", alpha="1.0")), r"\(forgetting\) alpha: expected a value < 1"),
    ("forgetting-alpha-nan", with_model(learner("forgetting", alpha=NAN)), r"\(forgetting\) alpha: expected a finite number"),
    ("forgetting-kappa-inf", with_model(learner("forgetting", kappa=INF)), r"\(forgetting\) kappa: expected a finite number"),
    ("filtered-q-unstable", with_model(learner("filtered", q_cutoff="1e-12", q_order="12")),
     r"\(filtered\) q_cutoff = 1e-12, q_order = 12: .*cannot be designed reliably"),
    ("filtered-q-order-13", with_model(learner("filtered", q_order="13")), r"\(filtered\) q_order: expected a value <= 12"),
    ("decreasing-delta-nan", with_model(learner("decreasing_gain", l='"lead"', delta=NAN)), r"\(decreasing_gain\) delta: expected a whole number"),
    ("noilc-too-big", with_model(learner("noilc"), **TF_MODEL) | {"reference": {"samples": "100000"}},
     r"\[learner\]: the lifted 'noilc' learner on N = 100000 samples .* needs ~298 GiB of memory, more than the memory budget of 4 GiB \(set COSIM_MEMORY_BUDGET"),
    ("quadratic-model-overflows", with_model(learner("quadratic"), kind='"tf"', num="[0.0, 1.0]", den="[1.0, -1000.0]"),
     r"\[learner\] quadratic: channel 0: the nominal model's impulse response over 101 samples overflows"),
    ("fnoilc-design-fails", with_model(learner("fnoilc"), kind='"tf"', num="[0.0, 1.0]", den="[1.0, -1e200]"),
     r"\[learner\] fnoilc: the Riccati or observer design on the nominal model failed"),
    ("estimate-nominal-zero-inertia", {"plant": {"fmu": '"two_mass"', "ilc_enters": None}, "reference": {"samples": None, "duration": "0.2"},
                                       "learner": {"__replace__": True, "kind": '"estimate"', "nominal": "{ J_m = 0.0 }"}},
     r"\[learner\] estimate nominal: J_m: expected a value > 0 but was 0"),
    ("estimate-nominal-nan", {"plant": {"fmu": '"two_mass"', "ilc_enters": None}, "reference": {"samples": None, "duration": "0.2"},
                              "learner": {"__replace__": True, "kind": '"estimate"', "nominal": "{ k = nan }"}},
     r"\(estimate\) nominal.k: expected a finite number but was nan"),
    # [model]
    ("tf-num-nan", with_model(learner("inverse"), kind='"tf"', num="[nan]", den="[1.0, -0.9]"), r"\[model\] \(tf\) num\[0\]: expected a finite number"),
    ("tf-den-inf", with_model(learner("inverse"), kind='"tf"', num="[1.0]", den="[1.0, inf]"), r"\[model\] \(tf\) den\[1\]: expected a finite number"),
    ("tf-den-zero-lead", with_model(learner("inverse"), kind='"tf"', num="[1.0]", den="[0.0, 1.0]"), r"\[model\] tf: den\[0\] must be non-zero"),
    ("tf-improper", with_model(learner("inverse"), kind='"tf"', num="[1.0, 2.0, 3.0]", den="[1.0, 0.5]"), r"\[model\] tf: num has 3 coefficients but den 2"),
    ("tf-badly-conditioned", with_model(learner("inverse"), kind='"tf"', num="[1.0]", den="[1e300, -1e300]"),
     r"\[model\] tf: num = \[1.0\], den = \[1e\+300, -1e\+300\]: Badly conditioned"),
    ("tf-domain-typo", with_model(learner("inverse"), kind='"tf"', domain='"zz"'), r"\[model\] \(tf\) domain: expected one of 'z', 's'"),
    ("zpk-pole-nan", with_model(learner("inverse"), kind='"zpk"', poles="[[nan, 0.0]]"), r"\[model\] \(zpk\) poles\[0\]\[0\]: expected a finite number"),
    ("zpk-gain-inf", with_model(learner("inverse"), kind='"zpk"', poles="[[-1.0, 0.0]]", gain=INF), r"\[model\] \(zpk\) gain: expected a finite number"),
    ("arx-na-negative", with_model(learner("inverse"), kind='"arx"', na="-1"), r"\[model\] \(arx\) na: expected a value >= 0"),
    ("arx-na-huge", with_model(learner("inverse"), kind='"arx"', na="1000000"), r"\[model\] \(arx\) na: expected a value <= 50"),
    ("arx-hold-huge", with_model(learner("inverse"), kind='"arx"', hold="1000000000"), r"\[model\] \(arx\) hold: expected a value <= 10000"),
    ("arx-too-long", with_model(learner("inverse"), kind='"arx"', bits="16", hold="100", periods="10"),
     r"\[model\] arx: the PRBS of bits = 16, periods = 10, hold = 100 is 65535000 samples: expected at most"),
    ("arx-amplitude-zero", with_model(learner("inverse"), kind='"arx"', amplitude="0.0"), r"\[model\] \(arx\) amplitude: expected a value > 0"),
    ("arx-amplitude-nan", with_model(learner("inverse"), kind='"arx"', amplitude=NAN), r"\[model\] \(arx\) amplitude: expected a finite number"),
    ("impulse-length-zero", with_model(learner("inverse"), kind='"impulse"', length="0"), r"\[model\] \(impulse\) length: expected a value >= 1"),
    ("impulse-length-huge", with_model(learner("inverse"), kind='"impulse"', length="1000000"), r"\[model\] \(impulse\) length: expected a value <= 4096"),
    ("impulse-amplitude-inf", with_model(learner("inverse"), kind='"impulse"', amplitude=INF), r"\[model\] \(impulse\) amplitude: expected a finite number"),
    ("model-kind-table", with_model(learner("inverse"), kind="{ a = 1 }"), r"\[model\] kind: expected a string .* but was a table"),
    # [disturbance]
    ("noise-variance-nan", {"disturbance": {"load": "{ variance = nan }"}}, r"\[disturbance\] load variance: expected a finite number but was nan"),
    ("noise-variance-inf", {"disturbance": {"measurement": "{ variance = inf }"}}, r"\[disturbance\] measurement variance: expected a finite number but was inf"),
    ("noise-variance-negative", {"disturbance": {"load": "{ variance = -1.0 }"}}, r"\[disturbance\] load variance: expected a value >= 0"),
    ("noise-order-zero", {"disturbance": {"load": '{ variance = 1.0, filter = "lowpass", order = 0 }'}}, r"\[disturbance\] load order: expected a value >= 1"),
    ("noise-order-huge", {"disturbance": {"load": '{ variance = 1.0, filter = "lowpass", order = 99 }'}}, r"\[disturbance\] load order: expected a value <= 12"),
    ("noise-cutoff-nan", {"disturbance": {"load": '{ variance = 1.0, filter = "lowpass", cutoff_hz = nan }'}}, r"\[disturbance\] load cutoff_hz: expected a finite number"),
    ("noise-cutoff-past-nyquist", {"disturbance": {"load": '{ variance = 1.0, filter = "lowpass", cutoff_hz = 5.0 }'}},
     r"\[disturbance\] load cutoff_hz: expected a cut-off below the Nyquist frequency 5 Hz"),
    ("noise-cutoff-ill-conditioned", {"disturbance": {"repeating": '{ variance = 1.0, filter = "lowpass", order = 12, cutoff_hz = 1e-10 }'}},
     r"\[disturbance\] repeating cutoff_hz = 1e-10 Hz, order = 12: .*cannot be designed reliably"),
    ("noise-filter-typo", {"disturbance": {"load": '{ variance = 1.0, filter = "low" }'}}, r"\[disturbance\] load filter: expected one of 'none', 'lowpass', 'highpass'"),
    ("noise-load-on-measured", {"disturbance": {"load_on_measured": "1"}}, r"\[disturbance\] load_on_measured: expected true or false"),
    # [log]
    ("log-signals-unknown", {"log": {"signals": '["q"]'}}, r"\[log\] signals: unknown signal 'q'"),
    ("log-rerun-number", {"log": {"rerun": "1"}}, r"\[log\] rerun: expected true or false but was 1"),
    ("log-plot-string", {"log": {"plot": '"yes"'}}, r"\[log\] plot: expected true or false but was the string 'yes'"),
    # [sweep], read by cosim run too (and checked there)
    ("sweep-runs-zero", {"sweep": {"runs": "0"}}, r"\[sweep\] runs: expected a value >= 1"),
    ("sweep-runs-nan", {"sweep": {"runs": NAN}}, r"\[sweep\] runs: expected a whole number"),
    ("sweep-time-negative", {"sweep": {"time": "-1.0"}}, r"\[sweep\] time: expected a value >= 0"),
    ("sweep-time-nan", {"sweep": {"time": NAN}}, r"\[sweep\] time: expected a finite number"),
    ("sweep-cases-number", {"sweep": {"cases": "[1]"}}, r"\[sweep\] cases\[0\]: expected a table but was 1"),
    ("sweep-grid-scalar", {"sweep": {"grid": '{ "learner.kappa" = 1.0 }'}}, r"\[sweep\] grid.learner.kappa: expected a non-empty list"),
]


def _refuse(tmp_path: Path, text: str, match: str, command: str = "run", env: dict | None = None,
            name: str = "recipe.toml", named: str | None = None) -> str:
    folder = tmp_path / "work"
    folder.mkdir(exist_ok=True)
    path = folder / name
    path.write_text(text)
    return _refuse_path(tmp_path, path, match, command, env, named)


def _refuse_path(tmp_path: Path, path: Path, match: str, command: str = "run", env: dict | None = None,
                 named: str | None = None) -> str:
    """Run ``command`` on ``path``: refused (exit 2, one line matching ``match`` that names ``named``,
    by default the recipe file), nothing touched outside the run folder, no trial run."""
    argv = {"run": ["run", path, "-q"], "analyze": ["analyze", path],
            "sweep": ["sweep", path, "-q", "--runs", "2", "--output", tmp_path / "work" / "runs" / "sweep"]}[command]
    saved = {k: os.environ.get(k) for k in (env or {})}
    os.environ.update(env or {})
    try:
        with TreeGuard(tmp_path, allowed=[tmp_path / "work" / "runs"]) as guard:
            outcome = cli(argv, cwd=tmp_path / "work")
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    line = assert_refused(outcome, 2, match)
    named = named or str(path)
    assert named in line, f"the line does not name {named}: {line}"
    guard.assert_untouched()
    trials = list((tmp_path / "work" / "runs").rglob("trial_*.parquet"))
    assert not trials, f"refused, but only after running trials: {trials}"
    return line


@pytest.mark.parametrize("changes, match", [c[1:] for c in BAD_NUMBERS], ids=[c[0] for c in BAD_NUMBERS])
def test_a_bad_number_is_refused_up_front_naming_its_key(tmp_path, changes, match):
    _refuse(tmp_path, recipe_text(changes), match)


# --- cosim analyze and cosim sweep refuse the same way ---------------------------------------------

ANALYZE = [
    ("q-unstable", {"learner": {"q_cutoff": "1e-12", "q_order": "12"}}, r"q_cutoff = 1e-12, q_order = 12: .*cannot be designed"),
    ("q-unstable-filtered", with_model(learner("filtered", q_cutoff="1e-11", q_order="10")), r"\(filtered\) q_cutoff = 1e-11, q_order = 10"),
    ("kappa-nan", {"learner": {"kappa": NAN}}, r"kappa: expected a finite number"),
    ("duration-inf", {"reference": {"samples": None, "duration": INF}}, r"duration: expected a finite number"),
    ("samples-too-many", {"reference": {"samples": "200000000"}}, r"samples: expected a value <= 100000000"),
    ("noise-variance-inf", {"disturbance": {"load": "{ variance = inf }"}}, r"load variance: expected a finite number"),
    ("analysis-too-big", {"reference": {"samples": "2000000"}},
     r"cosim analyze's Lanczos basis for N = 2000000 samples needs ~4.8 GiB of memory"),
]


@pytest.mark.parametrize("changes, match", [c[1:] for c in ANALYZE], ids=[c[0] for c in ANALYZE])
def test_cosim_analyze_refuses_bad_input(tmp_path, changes, match):
    _refuse(tmp_path, recipe_text(changes), match, command="analyze")


SWEEP = [
    ("grid-nan", {"sweep": {"grid": '{ "learner.kappa" = [1.0, nan] }'}}, r"\(heuristic\) kappa: expected a finite number but was nan"),
    ("case-unknown-plant", {"sweep": {"cases": '[{ label = "x", "plant.fmu" = "ltii" }]'}}, r"\[plant\] unknown bundled plant 'ltii'"),
    ("case-bad-parameter", {"sweep": {"cases": '[{ label = "x", "plant.parameters" = { order = 4294967297 } }]'}},
     r"parameter 'order' is an Integer \(FMI 2 Integer, 32-bit\)"),
    ("case-unstable-q", {"sweep": {"cases": '[{ label = "x", "learner.q_cutoff" = 1e-12, "learner.q_order" = 12 }]'}},
     r"q_cutoff = 1e-12, q_order = 12"),
    ("time-past-the-trial", {"sweep": {"time": "1000.0"}}, r"\[sweep\] time: expected a time within the trial \(at most 10 s\) but was 1000 s"),
]


@pytest.mark.parametrize("changes, match", [c[1:] for c in SWEEP], ids=[c[0] for c in SWEEP])
def test_cosim_sweep_refuses_bad_points_before_any_run(tmp_path, changes, match):
    _refuse(tmp_path, recipe_text(changes), match, command="sweep")


# --- FMU parameters: the FMI type's range, finite reals, strict booleans ----------------------------

PARAMETERS = [
    ("integer-wraps-to-1", "order = 4294967297", r"parameter 'order' is an Integer \(FMI 2 Integer, 32-bit\): expected a whole number in \[-2147483648, 2147483647\] but was 4294967297"),
    ("integer-wraps-to-2", "order = 4294967298", r"in \[-2147483648, 2147483647\] but was 4294967298"),
    ("integer-int32-max-plus-one", "order = 2147483648", r"in \[-2147483648, 2147483647\] but was 2147483648"),
    ("integer-int32-min-minus-one", "order = -2147483649", r"in \[-2147483648, 2147483647\] but was -2147483649"),
    ("integer-above-declared-max", "order = 11", r"parameter 'order': expected a value in \[1, 10\] \(the FMU's declared min/max\) but was 11"),
    ("integer-below-declared-min", "order = 0", r"parameter 'order': expected a value in \[1, 10\]"),
    ("integer-float", "order = 2.0", r"parameter 'order' is an Integer: expected a whole number but was 2.0"),
    ("integer-boolean", "order = true", r"parameter 'order' is an Integer: expected a whole number but was True"),
    ("integer-string", 'order = "2"', r"parameter 'order' is an Integer: expected a whole number but was '2'"),
    ("boolean-integer", "discrete = 1", r"parameter 'discrete' is a Boolean: expected true or false but was 1"),
    ("boolean-string", 'discrete = "true"', r"parameter 'discrete' is a Boolean: expected true or false but was 'true'"),
    ("real-nan", '"num[1]" = nan', r"parameter 'num\[1\]' is a Real: expected a finite number but was nan"),
    ("real-inf", '"den[1]" = inf', r"parameter 'den\[1\]' is a Real: expected a finite number but was inf"),
    ("real-overflowing-literal", '"den[1]" = 1e400', r"parameter 'den\[1\]' is a Real: expected a finite number but was inf"),
    ("real-huge-int", '"num[1]" = ' + "1" + "0" * 400, r"parameter 'num\[1\]' is a Real: expected a finite number"),
    ("real-below-declared-min", "Ts = 0.0", r"parameter 'Ts': expected a value >= 1e-12 \(the FMU's declared min/max\) but was 0"),
    ("real-string", 'Ts = "0.1"', r"parameter 'Ts' is a Real: expected a number but was '0.1'"),
    ("real-list", "Ts = [0.1]", r"parameter 'Ts' is a Real: expected a number but was \[0.1\]"),
    ("unknown-parameter", "orderr = 2", r"no variable 'orderr' to use as parameter \(did you mean 'order'\?\)"),
]


@pytest.mark.parametrize("assignment, match", [c[1:] for c in PARAMETERS], ids=[c[0] for c in PARAMETERS])
def test_an_fmu_parameter_that_the_fmu_cannot_take_as_written_is_refused(tmp_path, assignment, match):
    _refuse(tmp_path, recipe_text({"plant": {"parameters": "{ " + assignment + " }"}}), match)


def test_fmi3_integer_parameters_are_checked_against_their_own_width(tmp_path):
    changes = {"plant": {"fmi_version": "3", "parameters": "{ order = 2147483648 }"}}
    _refuse(tmp_path, recipe_text(changes), r"parameter 'order' is an Integer \(Int32\): expected a whole number in "
                                            r"\[-2147483648, 2147483647\] but was 2147483648")


# --- CSV references: strict, every bad cell named by line and column --------------------------------

CSV = [
    ("nan-cell", "0.0\n1.0\nnan\n", r"line 3, column 0: expected a finite number but found 'nan'"),
    ("nan-cell-with-header", "r\n0.0\nnan\n", r"line 3, column 0: expected a finite number but found 'nan'"),
    ("nan-in-first-row", "nan\n0.0\n1.0\n", r"line 1, column 0: expected a finite number but found 'nan'"),
    ("inf-cell", "0.0\ninf\n", r"line 2, column 0: expected a finite number but found 'inf'"),
    ("minus-infinity-cell", "0.0\n-Infinity\n", r"line 2, column 0: expected a finite number but found '-Infinity'"),
    ("huge-number", "0.0\n1e400\n", r"line 2, column 0: expected a finite number but found '1e400' \(beyond the largest double"),
    ("empty-cell", "0.0,1.0\n2.0,\n", r"line 2, column 1: expected a finite number but found an empty cell"),
    ("empty-cell-first-row", "0.0,\n2.0,3.0\n", r"line 1, column 1: expected a finite number but found an empty cell"),
    ("text-cell", "0.0\n1.0\nabc\n", r"line 3, column 0: expected a finite number but found 'abc'"),
    ("text-cell-other-column", "1.0,2.0\n3.0,four\n", r"line 2, column 1: expected a finite number but found 'four'"),
    ("underscore-number", "1.0\n1_000\n", r"line 2, column 0: expected a finite number but found '1_000'"),
    ("hex-number", "1.0\n0x10\n", r"line 2, column 0: expected a finite number but found '0x10'"),
    ("ragged-short", "1.0,2.0\n3.0\n", r"line 2 has 1 cell\(s\) but line 1 has 2"),
    ("ragged-long", "t,r\n1.0,2.0\n3.0,4.0,5.0\n", r"line 3 has 3 cell\(s\) but line 1 has 2"),
    ("blank-line-inside", "1.0\n\n2.0\n", r"line 2 has 0 cell\(s\) but line 1 has 1"),
    ("header-only", "time,r\n", r"has a header \(line 1: 'time,r'\) but no data rows"),
    ("empty-file", "", r"is empty: expected one number per row"),
    ("blank-lines-only", "\n\n\n", r"is empty"),
    ("too-few-rows", "0.0\n1.0\n", r"has 2 rows but the trial has 101 samples"),
    ("column-out-of-range", "0.0\n", r"has 1 column\(s\) but column = 3"),
    ("second-header", "t\nr\n1.0\n", r"line 2, column 0: expected a finite number but found 'r'"),
    ("quoted-text-is-a-header", '"a,b"\n"1.0"\n', r"has 1 rows but the trial has 101 samples"),
]


def _csv_recipe(column: int = 0, file: str = "ref.csv") -> str:
    return recipe_text({"reference": {"__replace__": True, "samples": "101", "kind": '"csv"', "file": f'"{file}"',
                                      "column": str(column)}})


@pytest.mark.parametrize("content, match", [c[1:] for c in CSV], ids=[c[0] for c in CSV])
def test_a_bad_csv_reference_is_refused_naming_the_file_line_and_column(tmp_path, content, match):
    folder = tmp_path / "work"
    folder.mkdir()
    csv = folder / "ref.csv"
    csv.write_text(content)
    line = _refuse(tmp_path, _csv_recipe(3 if "column = 3" in match else 0), match)   # one case asks for column 3
    assert str(csv) in line


BINARY_CSV = [
    ("latin-1", b"0.0\n1.0\n\xe9\n", r"line 3: expected UTF-8 text but found the byte 0xe9"),
    ("nul-byte", b"0.0\n1\x000\n", r"line 2: expected text but found a NUL byte"),
]


@pytest.mark.parametrize("content, match", [c[1:] for c in BINARY_CSV], ids=[c[0] for c in BINARY_CSV])
def test_a_binary_csv_reference_is_refused(tmp_path, content, match):
    folder = tmp_path / "work"
    folder.mkdir()
    (folder / "ref.csv").write_bytes(content)
    _refuse(tmp_path, _csv_recipe(), match)


def test_a_csv_reference_that_is_a_directory_or_missing_is_refused(tmp_path):
    (tmp_path / "work" / "ref.csv").mkdir(parents=True)
    _refuse(tmp_path, _csv_recipe(), r"ref.csv: is a folder, expected a CSV file")
    _refuse(tmp_path, _csv_recipe(file="nope.csv"), r"csv reference: .*nope.csv: no such CSV file")
    _refuse(tmp_path, _csv_recipe(file=""), r"csv reference: file: expected the path of a CSV file but was empty")
    _refuse(tmp_path, _csv_recipe(file="/dev/null"), r"/dev/null: is a device, expected a regular CSV file")


# --- recipe files that are not recipes ----------------------------------------------------------

RECIPE_FILES = [
    ("latin-1", "latin1.toml", b"[run]\ntrials = 2\n# caf\xe9\n", r"expected UTF-8 text but line 3 holds the byte 0xe9"),
    ("utf-16", "utf16.toml", "[run]\n".encode("utf-16"), r"(NUL byte|UTF-8)"),
    ("nul-byte", "binary.toml", b"[run]\x00\x01\x02", r"expected a TOML text file but found a NUL byte at line 1"),
    ("elf-binary", "binary2.toml", b"\x7fELF\x02\x01\x01\x00" + bytes(64), r"NUL byte"),
    ("empty", "empty.toml", b"", r"the recipe file is empty"),
    ("whitespace-only", "blank.toml", b"\n  \n\t\n", r"the recipe file is empty"),
    ("comment-only", "comment.toml", b"# nothing here\n", r"missing section \[plant\]"),
    ("not-toml", "broken.toml", b"[run\ntrials = 2\n", r"not valid TOML"),
    ("toml-duplicate-key", "dup.toml", b"[run]\ntrials = 2\ntrials = 3\n", r"not valid TOML"),
    ("huge", "huge.toml", b"# " + b"x" * (5 * 2**20) + b"\n", r"the recipe file is 5.0 MiB: expected at most 4 MiB"),
    ("key-with-newline", "newline.toml", recipe_text({"run": {'"tri\\nals"': "2"}}).encode(),
     r"\[run\]: unknown key 'tri\\nals'"),
]


@pytest.mark.parametrize("name, content, match", [c[1:] for c in RECIPE_FILES], ids=[c[0] for c in RECIPE_FILES])
def test_a_recipe_file_that_is_not_a_recipe_is_refused_in_one_line(tmp_path, name, content, match):
    folder = tmp_path / "work"
    folder.mkdir()
    path = folder / name
    path.write_bytes(content)
    for command in ("run", "analyze"):
        _refuse_path(tmp_path, path, match, command)


def test_a_recipe_path_that_is_a_directory_a_pipe_or_missing_is_refused(tmp_path):
    folder = tmp_path / "work"
    (folder / "recipe.toml").mkdir(parents=True)
    _refuse_path(tmp_path, folder / "recipe.toml", r"is a folder, expected a recipe file")
    os.mkfifo(folder / "pipe.toml")
    _refuse_path(tmp_path, folder / "pipe.toml", r"pipe.toml: is a named pipe \(FIFO\), expected a regular recipe file")
    (folder / "dangling.toml").symlink_to(folder / "nowhere.toml")
    _refuse_path(tmp_path, folder / "dangling.toml", r"no such recipe file")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file without read permission")
def test_an_unreadable_recipe_file_is_refused(tmp_path):
    folder = tmp_path / "work"
    folder.mkdir()
    path = folder / "secret.toml"
    path.write_text(recipe_text({}))
    path.chmod(0)
    try:
        _refuse_path(tmp_path, path, r"cannot read the recipe file: Permission denied")
    finally:
        path.chmod(0o644)


# --- budgets: refused before the first big allocation, with the estimate and how to change it ------

BUDGETS = [
    ("trials-fill-the-disk", {"run": {"trials": "1000000000"}}, None,
     r"the run would write ~\d.* TiB, more than the disk budget of 20 GiB \(set COSIM_DISK_BUDGET"),
    ("samples-beyond-memory", {"reference": {"samples": "100000000"}}, None,
     r"a trial of 100000000 samples x 1 channel\(s\) .* needs ~8.\d+ GiB of memory, more than the memory budget of 4 GiB \(set COSIM_MEMORY_BUDGET"),
    ("duration-beyond-memory", {"reference": {"samples": None, "duration": "5e6"}}, None,
     r"a trial of 50000001 samples .* needs ~4.\d+ GiB of memory"),
    ("small-memory-budget", {}, {"COSIM_MEMORY_BUDGET": "1K"}, r"needs ~\d+.* KiB of memory, more than the memory budget of 1 KiB"),
    ("small-disk-budget", {"run": {"trials": "1000"}}, {"COSIM_DISK_BUDGET": "1M"},
     r"the run would write ~\d.* MiB, more than the disk budget of 1 MiB"),
    ("bad-memory-budget", {}, {"COSIM_MEMORY_BUDGET": "lots"}, r"COSIM_MEMORY_BUDGET: expected a size in bytes"),
    ("bad-disk-budget", {}, {"COSIM_DISK_BUDGET": "-5G"}, r"COSIM_DISK_BUDGET: expected a size in bytes"),
    ("fnoilc-beyond-memory", with_model(learner("fnoilc")) | {"reference": {"samples": "50000000"}}, None,
     r"(the fnoilc learner|a trial of 50000000 samples).* needs ~\d"),
]


@pytest.mark.parametrize("changes, env, match", [c[1:] for c in BUDGETS], ids=[c[0] for c in BUDGETS])
def test_a_run_beyond_the_budget_is_refused_with_the_estimate(tmp_path, changes, env, match):
    # a budget variable that cannot be read is named itself (it belongs to no recipe)
    bad_variable = next((k for k, v in (env or {}).items() if not v[0].isdigit()), None)
    line = _refuse(tmp_path, recipe_text(changes), match, env=env, named=bad_variable)
    assert "Traceback" not in line


def test_the_trials_option_is_held_to_the_disk_budget_too(tmp_path):
    folder = tmp_path / "work"
    folder.mkdir()
    path = folder / "recipe.toml"
    path.write_text(recipe_text({}))
    with TreeGuard(tmp_path, allowed=[folder / "runs"]) as guard:
        outcome = cli(["run", path, "-q", "--trials", "1000000000"], cwd=folder)
    assert_refused(outcome, 2, r"1000000000 trial\(s\) .* the run would write ~.* more than the disk budget")
    guard.assert_untouched()


# --- accepted: values on the boundaries must run ---------------------------------------------------

ACCEPTED = [
    ("samples-two", {"reference": {"samples": "2"}}),
    ("duration-one-step", {"reference": {"samples": None, "duration": "0.1"}}),
    ("trials-one", {"run": {"trials": "1"}}),
    ("seed-largest", {"run": {"seed": "9223372036854775807"}}),
    ("divergence-inf", {"run": {"divergence_factor": INF}}),
    ("divergence-just-above-one", {"run": {"divergence_factor": "1.0000001"}}),
    ("tolerance-zero", {"run": {"tolerance": "0.0"}}),
    ("delta-zero", {"learner": {"delta": "0"}}),
    ("kappa-zero", {"learner": {"kappa": "0.0"}}),
    ("kappa-negative", {"learner": {"kappa": "-0.5"}}),
    ("kappa-integer", {"learner": {"kappa": "1"}}),
    ("q-cutoff-low-but-sound", {"learner": {"q_cutoff": "0.001", "q_order": "2"}}),
    ("q-cutoff-high", {"learner": {"q_cutoff": "0.999", "q_order": "12"}}),
    ("q-order-max", {"learner": {"q_cutoff": "0.2", "q_order": "12"}}),
    ("positions-one", {"reference": {"positions": "[0.5]"}}),
    ("positions-large-finite", {"reference": {"positions": "[0.0, 1e6, 0.0]"}}),
    ("dwell-zero", {"reference": {"dwell": "0.0"}}),
    ("start-zero", {"reference": {"start": "0.0"}}),
    ("forgetting-alpha-zero", with_model(learner("forgetting", alpha="0.0"))),
    ("inverse-h-b-just-below-one", with_model(learner("inverse", h_b="0.999"))),
    ("noise-variance-zero", {"disturbance": {"load": "{ variance = 0.0 }"}}),
    ("noise-lowpass-sound", {"disturbance": {"load": '{ variance = 1e-6, filter = "lowpass", order = 12, cutoff_hz = 0.5 }'}}),
    ("noise-highpass", {"disturbance": {"measurement": '{ variance = 1e-6, filter = "highpass", order = 4, cutoff_hz = 4.9 }'}}),
    ("parameter-order-in-range", {"plant": {"parameters": "{ order = 2 }"}}),
    ("parameter-int32-min-rejected-by-declared-min-only", {"plant": {"parameters": '{ "den[1]" = -0.5 }'}}),
    ("parameter-boolean", {"plant": {"parameters": "{ discrete = true }"}}),
    ("parameter-real-as-int", {"plant": {"parameters": "{ Ts = 1 }", "step": "1.0"}}),
    ("fmi3-build", {"plant": {"fmi_version": "3", "parameters": "{ order = 1 }"}}),
    ("sweep-table-ignored-by-run", {"sweep": {"runs": "3", "time": "5.0"}}),
]


@pytest.mark.parametrize("changes", [c[1] for c in ACCEPTED], ids=[c[0] for c in ACCEPTED])
def test_boundary_valid_values_run(tmp_path, changes):
    folder = tmp_path / "work"
    folder.mkdir()
    path = folder / "recipe.toml"
    path.write_text(recipe_text(changes))
    with TreeGuard(tmp_path, allowed=[folder / "runs"]) as guard:
        outcome = cli(["run", path, "-q"], cwd=folder)
    if changes.get("learner", {}).get("kappa") in ("0.0", "-0.5"):
        # accepted and run to the end; a gain of 0 learns nothing and a negative one learns the wrong
        # way, which the run says in its last line and exit code 5
        assert outcome.code == 5 and "Traceback" not in outcome.err, outcome.err
        assert "not converging: learning RMS " in assert_one_line(outcome)
    else:
        assert_ok(outcome)
    guard.assert_untouched()


GOOD_CSV = [
    ("header", "time,r\n" + "".join(f"{i / 10},{i / 100}\n" for i in range(101)), 1, 0.0, 1.0),
    ("no-header", "".join(f"{i / 100}\n" for i in range(101)), 0, 0.0, 1.0),
    ("bom-no-header", "\ufeff" + "".join(f"{i / 100}\n" for i in range(101)), 0, 0.0, 1.0),
    ("bom-header", "\ufeffr\n" + "".join(f"{i / 100}\n" for i in range(101)), 0, 0.0, 1.0),
    ("crlf-and-trailing-blank-lines", "".join(f"{i / 100}\r\n" for i in range(101)) + "\r\n\r\n", 0, 0.0, 1.0),
    ("more-rows-than-samples", "".join(f"{i / 100}\n" for i in range(500)), 0, 0.0, 1.0),
    ("exponents-and-signs", "r\n+1e-3\n" + "".join(f"{-i:.1e}\n" for i in range(1, 100)) + ".5\n", 0, 1e-3, 0.5),
    ("spaces-around-cells", "".join(f" {i / 100} , 7 \n" for i in range(101)), 0, 0.0, 1.0),
]


@pytest.mark.parametrize("content, column, first, last", [c[1:] for c in GOOD_CSV], ids=[c[0] for c in GOOD_CSV])
def test_a_sound_csv_reference_is_read_without_losing_a_row(tmp_path, content, column, first, last):
    from cosim.references import read_csv_column

    folder = tmp_path / "work"
    folder.mkdir()
    (folder / "ref.csv").write_text(content, newline="")
    values = read_csv_column(folder / "ref.csv", column)
    assert values[0] == pytest.approx(first) and values[100] == pytest.approx(last)
    path = folder / "recipe.toml"
    path.write_text(_csv_recipe(column))
    assert_ok(cli(["run", path, "-q"], cwd=folder))


def test_a_recipe_with_a_byte_order_mark_runs(tmp_path):
    folder = tmp_path / "work"
    folder.mkdir()
    path = folder / "bom.toml"
    path.write_bytes("\ufeff".encode() + recipe_text({}).encode())
    assert_ok(cli(["run", path, "-q"], cwd=folder))


def test_analyze_accepts_a_sound_q(tmp_path):
    folder = tmp_path / "work"
    folder.mkdir()
    path = folder / "recipe.toml"
    path.write_text(recipe_text({"learner": {"q_cutoff": "0.2", "q_order": "4"}}))
    outcome = cli(["analyze", path], cwd=folder)
    assert_ok(outcome)
    assert re.search(r"spectral radius", outcome.out)


def test_the_corpus_is_large_enough():
    refused = (len(BAD_NUMBERS) + len(ANALYZE) + len(SWEEP) + len(PARAMETERS) + 1 + len(CSV) + len(BINARY_CSV) + 3
               + len(RECIPE_FILES) + 3 + len(BUDGETS) + 1)
    assert refused >= 150, refused
    assert len(ACCEPTED) + len(GOOD_CSV) >= 30


# --- FMU parameters reach the FMU as written, or not at all (real FMUs, read back by their behaviour) ---


def test_an_in_range_integer_reaches_the_fmu_and_its_32_bit_wrap_is_refused():
    import numpy as np

    from cosim.errors import PlantError
    from cosim.plant import open_plant

    # order = 2 with num/den of a pure two-sample delay: y[n] = u[n - 2] -- only if the FMU got order = 2
    delay = {"order": 2, "num[0]": 0.0, "num[1]": 0.0, "num[2]": 1.0, "den[0]": 1.0, "den[1]": 0.0, "den[2]": 0.0}
    impulse = np.zeros(6)
    impulse[0] = 1.0
    with open_plant("lti", parameters=delay) as plant:
        y = plant.run_trial(impulse).measured[:, 0]
    assert y.tolist() == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    # 4294967298 would arrive as 2 through a 32-bit fmi2Integer: the same run, silently, with the wrong
    # number recorded in summary.json -- so it must be refused, with the type's range
    with pytest.raises(PlantError, match=r"parameter 'order' is an Integer \(FMI 2 Integer, 32-bit\): expected a whole "
                                         r"number in \[-2147483648, 2147483647\] but was 4294967298"):
        open_plant("lti", parameters={**delay, "order": 2**32 + 2})


def test_an_fmi3_uint64_structural_parameter_is_range_checked_and_reaches_the_fmu(array_fmu):
    import numpy as np
    from scipy import signal

    from cosim.errors import PlantError
    from cosim.plant import FmuPlant

    for bad in (2**64 + 2, -1):
        with pytest.raises(PlantError, match=r"parameter 'n' is an Integer \(UInt64\): expected a whole number in "
                                             r"\[0, 18446744073709551615\] but was"):
            FmuPlant(array_fmu, inputs=["u[0]"], measured=["y[0]"], parameters={"n": bad})
    with pytest.raises(PlantError, match=r"parameter 'n': expected a value in \[1, 4\]"):
        FmuPlant(array_fmu, inputs=["u[0]"], measured=["y[0]"], parameters={"n": 5})
    # n = 2 reaches the FMU: its arrays have two elements, and channel 1 answers with its own gain g[1] = 2
    with pytest.raises(PlantError, match=r"variable 'u' has 2 elements, index 2 is out of range"):
        FmuPlant(array_fmu, inputs=["u[2]"], measured=["y[0]"], parameters={"n": 2})
    u = np.sin(np.linspace(0, 3, 40))
    with FmuPlant(array_fmu, inputs=["u[1]"], measured=["y[1]"], controlled=["y[1]"], parameters={"n": 2}) as plant:
        y = plant.run_trial(u).measured[:, 0]
    np.testing.assert_allclose(y, signal.lfilter([0.0, 0.09516 * 2.0], [1.0, -0.9048], u), rtol=1e-12, atol=1e-15)


FMI_TYPES = [("Int8", -(2**7), 2**7 - 1), ("Int16", -(2**15), 2**15 - 1), ("Int32", -(2**31), 2**31 - 1),
             ("Int64", -(2**63), 2**63 - 1), ("UInt8", 0, 2**8 - 1), ("UInt16", 0, 2**16 - 1),
             ("UInt32", 0, 2**32 - 1), ("UInt64", 0, 2**64 - 1), ("Integer", -(2**31), 2**31 - 1)]


@pytest.mark.parametrize("vtype, low, high", FMI_TYPES, ids=[t[0] for t in FMI_TYPES])
def test_every_fmi_integer_type_takes_exactly_its_range(vtype, low, high):
    from cosim.errors import PlantError
    from cosim.fmu.parameters import coerce

    assert coerce("fmu", "p", vtype, low) == low and coerce("fmu", "p", vtype, high) == high
    for outside in (low - 1, high + 1):
        with pytest.raises(PlantError, match=rf"expected a whole number in \[{low}, {high}\] but was"):
            coerce("fmu", "p", vtype, outside)


def test_a_float32_parameter_must_fit_a_float32_and_every_real_must_be_finite():
    from cosim.errors import PlantError
    from cosim.fmu.parameters import coerce

    assert coerce("fmu", "p", "Float32", 3.4e38) == 3.4e38
    with pytest.raises(PlantError, match=r"is a Float32: expected a number of magnitude at most 3.4028235e\+38"):
        coerce("fmu", "p", "Float32", 3.5e38)
    for vtype in ("Real", "Float64", "Float32"):
        for bad in (float("nan"), float("inf"), -float("inf")):
            with pytest.raises(PlantError, match=r"expected a finite number"):
                coerce("fmu", "p", vtype, bad)
    assert coerce("fmu", "p", "Float64", 1e308) == 1e308
    with pytest.raises(PlantError, match=r"expected a value in \[0, 1\] \(the FMU's declared min/max\) but was 2"):
        coerce("fmu", "p", "Float64", 2, (0.0, 1.0))
