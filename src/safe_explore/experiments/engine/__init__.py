"""The experiment engine: the resumable runner and its executors (serial, local processes,
Ray), configs, claims, reports (Markdown and HTML), plots, GIFs and reproduction."""
