"""SPH heat conduction for laser heating, on PETSc."""
