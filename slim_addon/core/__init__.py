"""The add-on's pure-numpy core: never imports bpy, so the CLI, scripts and
tests use it without Blender. Data flows one way through its groups:

    model/     SlimModel, the local polynomials (the data everything shares)
    formats/   .slim, .slim2t, scans, meshes, PNG: bytes <-> model and arrays
    render/    the float64 reference ray caster and its camera and options
    fit/       scans -> SlimModel (hierarchical, sparse, low degree)
    lod/       the hierarchy flattened, and its level-of-detail cut
    mesh/      the blended field and its polygonizer (meshes for Cycles)

No group imports from one listed below it (formats and model aside);
errors.py is the one error vocabulary of them all."""
