"""Built-in method plugins (installed as ``lfdbench.methods``).

Each module or package here is one provider and owns all of its code:
``dmp`` (DMP), ``gmr`` (SEDS and CLF-DM, sharing one Gaussian mixture
regression), ``polyfield`` (VF-P and CVF-P), ``neural`` (NN/BC, SDS-EF and SDD
in JAX; needs the extra ``lfdbench[neural]``). They use only the public API,
``from lfdbench import ...``.
"""
