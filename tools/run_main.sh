#!/usr/bin/env bash
# The main job: the headline experiment of each paper through ROS (seed 1's elastic
# ball, Cases I-III; seed 2's SCBF supervisor), every node a separate ROS 2 process
# in lockstep, the two experiments at the same time, each on a free ROS domain it
# claims (printed; --domain-id N: one after the other on N), and one summary page: out/main/<time>/summary.md, each paper claim beside
# the paper's number and ours, with the figures.
#   bash tools/run_main.sh [--duration S] [--domain-id N]   the main job (robot_impedance.experiments.main_job)
#   bash tools/run_main.sh seed1 [...]     seed 1's elastic-ball experiment (Cases I-III)
#   bash tools/run_main.sh seed2 [...]     seed 2's SCBF supervisor experiment (three variants)
#   bash tools/run_main.sh comanip [STUDY] [...]  seed 1 §3 co-manipulation: stability | writing | all (default)
#   bash tools/run_main.sh <scenario> ...  scenarios of config/scenarios (run_scenario options),
#                                          e.g. gravity_panda gravity_lwr4 (gravity compensation)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/venv.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
cd "$ROOT"
if [ "$#" -eq 0 ] || [ "${1#--}" != "$1" ]; then exec python -m robot_impedance.experiments.main_job "$@"; fi
if [ "$1" = "seed1" ]; then shift; exec python -m robot_impedance.experiments.seed1 "$@"; fi
if [ "$1" = "seed2" ]; then shift; exec python -m robot_impedance.experiments.seed2 "$@"; fi
if [ "$1" = "comanip" ]; then
  shift
  case "${1:-}" in stability|writing|all) ;; *) set -- all "$@";; esac
  exec python -m robot_impedance.experiments.comanip "$@"
fi
exec python -m robot_impedance.experiments.scenario "$@"
