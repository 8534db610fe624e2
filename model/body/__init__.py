"""Body models: SMPL-layout skinning (`lbs`), the `SMPL` layer and its loaders (`smpl`),
joint vocabularies (`joints`) and the embedded free default body (`assets/`, rebuilt by
`build_default`). Importing this package imports nothing heavy."""
