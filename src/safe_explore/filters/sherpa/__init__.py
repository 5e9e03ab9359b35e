"""The SHERPA family (docs/methods.md §3-§5): SHERPA, OptiSHERPA, their backup search,
closeness to the visited set, the fused tube validation kernel and OptiSHERPA's metric."""
