"""The simulation study of the paper's Table I: Lissajous trajectories with peak speeds spread
over 1.5-3.5 m/s, four scenarios, each controller; payload RMSE (mean +- std over trials) and
the perception violation rate (share of trials with h(x) < 0 at some time).

Three rooms: :mod:`~eshpc.study.table1.variants` (departures from the configuration of record),
:mod:`~eshpc.study.table1.protocol` (the grid and how it is flown) and
:mod:`~eshpc.study.table1.report` (aggregation, the paper's table, files, verdicts). Their
public names, and the study's scenarios and intervals from their own homes
(:mod:`eshpc.study.scenarios`, :mod:`eshpc.study.statistics`), can be imported from here.
"""

from eshpc.study.scenarios import (BRANCHING_SCENARIOS, SCENARIOS, TABLE1_PUSH_START_S, Trial, push_magnitude,
                                    scenario_fly_kwargs)
from eshpc.study.statistics import BOOTSTRAP_RESAMPLES, mean_interval, reduction_interval, wilson_interval
from eshpc.study.table1.report import (PAPER_TABLE1, TRACKING_TOLERANCE_PTS, aggregate, load_results, load_rows,
                                       table1_markdown, verdicts, verdicts_across, write_results)
from eshpc.study.table1.protocol import (PROTOCOL_CONTROLLERS, PROTOCOL_SEEDS, PROTOCOL_VARIANT, TABLE1, Table1Sweep,
                                         compile_trial_controllers, protocol_trials, run_table1, run_trial, run_variants,
                                         trials)
from eshpc.study.table1.variants import (DISTURBANCE_VARIANTS, LADDER, SLACK_PUSH_N, SLACK_PUSH_S, TUNED_VARIANTS, VARIANTS,
                                         flown_trial, study_variant, tuned_config, tuned_config_path, variant_options,
                                         wide_variant)

__all__ = ["PAPER_TABLE1", "PROTOCOL_SEEDS", "PROTOCOL_CONTROLLERS", "PROTOCOL_VARIANT", "protocol_trials",
           "LADDER", "VARIANTS", "TUNED_VARIANTS", "study_variant", "wide_variant", "variant_options", "DISTURBANCE_VARIANTS", "tuned_config", "tuned_config_path",
           "trials", "flown_trial", "Table1Sweep", "TABLE1", "run_trial", "compile_trial_controllers", "run_table1",
           "run_variants", "TRACKING_TOLERANCE_PTS", "aggregate", "table1_markdown", "write_results", "load_results", "load_rows", "verdicts",
           "verdicts_across"]
