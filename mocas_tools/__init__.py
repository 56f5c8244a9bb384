"""Recordings in, windows out: sources, the modality spec, decoding, windowing,
the Parquet window dataset, the synthetic cohort and the artifact store."""
