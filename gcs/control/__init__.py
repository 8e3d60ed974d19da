"""The flocking laws: pure numpy, no I/O, vectorised over all vehicles."""
