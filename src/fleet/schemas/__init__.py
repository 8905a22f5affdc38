"""Wire formats, messages and scenario files: pure data, no I/O."""
