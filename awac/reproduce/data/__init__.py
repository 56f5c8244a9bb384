"""The paper's own data (Tables S1 and S3), shipped with the package."""
