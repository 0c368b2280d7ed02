# Default preset: CPU-sized, runs on one 2-core machine.
{}
