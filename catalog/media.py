"""Media types the catalog itself reads (the rest are its users' business)."""

PARQUET = "application/vnd.apache.parquet"
OCTET = "application/octet-stream"


# File extensions of the media types pdbv writes, for artifacts copied out as files.
EXTENSIONS = {
    PARQUET: ".parquet",
    "image/png": ".png",
    "application/x-npz": ".npz",
    "application/json": ".json",
    "application/json; format=deepmimic": ".json",
    "application/x-mcap": ".mcap",
    "application/x-mcap; profile=pdbv.session": ".mcap",
    "text/plain; format=bvh": ".bvh",
    "text/plain; format=seg": ".seg",
    OCTET: ".bin",
}


def file_extension(media_type: str) -> str:
    """The extension a file of ``media_type`` carries (``.bin`` for types pdbv does not know)."""
    return EXTENSIONS.get(media_type, EXTENSIONS.get(media_type.split(";")[0].strip(), ".bin"))
