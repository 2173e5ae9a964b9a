"""The kernel: what every package shares (tag families, ...); it imports no package of ours."""
