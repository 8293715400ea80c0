"""scikit-fem reference solve of sphpetsc scenes."""
