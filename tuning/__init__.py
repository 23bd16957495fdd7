"""omnijax's application layer: the command line, run outputs and manifests, and (in later
issues) Monte Carlo evaluation and gain tuning. Builds on `omnijax`; `omnijax` never imports it."""
