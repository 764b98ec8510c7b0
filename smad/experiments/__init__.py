"""Experiments of thesis chapter 7: trial protocol, test conditions A/B/C, metrics, campaigns,
reports and plots. Definitions are documented in docs/experiments.md."""
