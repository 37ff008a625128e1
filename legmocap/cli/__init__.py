"""The ``legmocap`` command line (click): parse, call one library function, print a summary."""
