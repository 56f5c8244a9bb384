"""`awac demo`: the whole pipeline on the embedded default, and its report."""
