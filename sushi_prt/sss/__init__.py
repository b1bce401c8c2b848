"""Subsurface scattering: the dipole and the bake's SS pass.

Takes a translucent receiver's surface samples, their areas and the irradiance transfer of a
pass, gives the exit transfer (:func:`~.subsurface.scatter`): Jensen et al.'s dipole
(:mod:`~.dipole`: R_d, the area-integrated kernel, cut-off and exact scatter sums) over the
receiver's own samples, summed by Jensen & Buhler's octree (:mod:`~.hierarchy`, a Dr.Jit
kernel), with the medium resolved from the header, the scene and the measured table
(:func:`~.subsurface.dipole_material`). :mod:`~.tabulated`: the Monte Carlo profile of the
semi-infinite medium, ``SSSModel(tabulated)``'s kernel, summed by the same code
(:data:`~.dipole.Profile`, :func:`~.subsurface.kernel_profile`). :mod:`~.profiles`: photon
beam diffusion, an analytic thick-object profile (measured, not used by the bake).
:mod:`~.walk`: volumetric random walks inside a receiver's closed mesh (``SSSModel(walk)``, and
``auto``'s choice for thin objects), the transfer that matches ``volpath`` on small and thin
objects.
"""
