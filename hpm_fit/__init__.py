"""The human performance model: Yerkes-Dodson Gaussians per CWL source, their
weighted combination, workload->CWL slopes, fitting and bootstrap intervals."""

from hpm_fit.model import SOURCES, HumanPerformanceModel, SourceModel

__all__ = ["SOURCES", "HumanPerformanceModel", "SourceModel", "fit_hpm"]


def __getattr__(name: str):
    # The fitting code pulls in scipy; the allocator only needs the model, so
    # it is imported on first use.
    if name == "fit_hpm":
        from hpm_fit.estimate import fit_hpm
        return fit_hpm
    raise AttributeError(f"module 'hpm_fit' has no attribute {name!r}")
