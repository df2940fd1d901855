"""Human intention recognition: the estimator library, the evaluation and the converters."""
