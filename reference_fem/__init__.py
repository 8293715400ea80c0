"""scikit-fem reference solve of sphpetsc scenes (gmsh meshes, P1/P2 tetrahedra, Crank-Nicolson).

    from reference_fem import solve, build_mesh
    result = solve(scene, order=2, level=0)          # FemResult

See :mod:`reference_fem.solver` for the method, :mod:`reference_fem.mesh` for the meshes,
:mod:`reference_fem.bed` for the powder layer (the exact optical depth through the gaps and the
bed's absorbed power), :mod:`reference_fem.lattice` for the FE solve on a lattice's cells (a
diagnostic of the staircase) and :mod:`reference_fem.cli` for ``python -m reference_fem``.
"""

from .mesh import FemMesh, MeshParams, build_mesh
from .solver import FemResult, probe_matrix, solve

__all__ = ["FemMesh", "FemResult", "MeshParams", "build_mesh", "probe_matrix", "solve"]
