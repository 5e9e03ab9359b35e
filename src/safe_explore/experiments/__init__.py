"""Experiments: the resumable runner and its executors (serial, local processes, Ray), the
registry of named experiments (:mod:`safe_explore.experiments.registry`, ``safe-explore
list``), each experiment's config and run function, reports and plots."""
