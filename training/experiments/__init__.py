"""The paper's experiments, each a module that writes JSON, a Markdown table and plots."""
