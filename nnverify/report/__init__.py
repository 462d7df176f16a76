"""What a run produces: results, the report of a property file, VNN-COMP answers and maps."""
