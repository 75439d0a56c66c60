"""OmniFit model: the compact landmark/scale/image network and SMPL-X fitting."""
