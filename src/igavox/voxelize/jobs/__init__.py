"""Runs over many frames: into a resumable store (:mod:`.run`), across a Dask cluster
(:mod:`.distributed`), within a memory budget (:mod:`.memory`), and fields added to an
existing store (:mod:`.add_fields`)."""
