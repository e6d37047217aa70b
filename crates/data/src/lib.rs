//! edf-data: Point clouds, demonstrations and MCAP datasets that Foxglove opens.
