"""Campaigns: Monte Carlo runs and parameter sweeps on Dask distributed (DESIGN 9).

A campaign is N seeds of a scenario (for each value of an optional swept parameter), each
run a whole single-process graph (run_all.py --single-process) on its own ROS domain and
run folder, executed by a Dask worker: an embedded LocalCluster (one worker process per
core) by default, or an existing cluster given by its scheduler address. The campaign
folder holds campaign.json: the definition (scenario and parameter texts, seeds, sweep),
and one record per finished run (seed, drawn dispersion, worker and host, wall time, exit
code, estimates with their sigma, bag digest, code revision), written as each run
finishes. A run lost with its worker is run again elsewhere by Dask; an interrupted
campaign is completed by --resume; --rerun K repeats run K and compares.
"""

from aist_selfdiag.runtime.campaign.cli import compare, main, rerun
from aist_selfdiag.runtime.campaign.cluster import CampaignProgress, format_eta
from aist_selfdiag.runtime.campaign.spec import parse_sweep, split_values, sweep_scenario

__all__ = ['CampaignProgress', 'compare', 'format_eta', 'main', 'parse_sweep', 'rerun',
           'split_values', 'sweep_scenario']
