"""The raycheck command line: a thin layer over tracer, exporters, reference and reports."""
