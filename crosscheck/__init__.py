"""Cross-checks of the SPH solver against the FEM reference and the analytic solution: the only
layer that knows both solvers (DESIGN.md).

* ``compare``: one scene through SPH (in process, every rank) and FEM (rank 0), report and figures;
* ``study``: the accuracy-cost study of a scene (SPH configurations as sub-runs, FEM in process);
* ``subruns``: a sub-run's command line as a user would type it (also used by benchmarks/);
* ``judging``: the reference, the points and the eq. 10 errors every configuration is judged by.

Nothing is imported here, so ``crosscheck.subruns`` can be used without initialising PETSc.
"""
