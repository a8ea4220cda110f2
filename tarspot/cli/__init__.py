"""Command-line interface (thin: parse options, call one library function, format the result)."""
