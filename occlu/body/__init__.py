"""Bodies: the model (skeleton + skinned mesh), the embedded bank, SMPL-family bodies, skinning, posing, normals."""
