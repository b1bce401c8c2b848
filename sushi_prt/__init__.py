"""sushi-prt: a precomputed-radiance-transfer (PRT) baker on Mitsuba 3 and Dr.Jit."""

__version__ = "0.1.0"
