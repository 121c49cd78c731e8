"""Media types the catalog itself reads (the rest are its users' business)."""

PARQUET = "application/vnd.apache.parquet"
OCTET = "application/octet-stream"
