"""Expert demonstrations on disk: the shortest-path expert's episodes, sharded, checksummed, resumable.

A collection is a directory::

    index.json        format version, the collection settings, the dataset hash, one entry per finished shard
    shard-00000/      split episodes [0, K): one ``.npy`` file per array and a ``meta.json``
    shard-00001/      episodes [K, 2K) ...

``skena_bench.demos.store.ARRAYS`` lists every array and what it holds: per step the depth
(uint16 millimetres), the odometry pose, the action taken and the expert's action, the goal in
the start frame and the geodesic distance to it; per episode the sketch and its markers. A
collection made with ``--rgb`` (a renderer that draws RGB: tiny or egl) also holds the RGB camera
per step (``rgb``, uint8 channels first); one made without it is byte-identical to one made before
the option existed.

Plain ``.npy`` files, because ``np.load(mmap_mode="r")`` maps them without reading or copying
(an ``.npz`` member is always read whole), so a loader touches only the rows it samples. Depth is
stored as uint16 millimetres: the same two bytes as float16, but a uniform 1 mm step over the
0.5-5 m range where float16's step grows to 4 mm.

Each shard is written into a temporary folder, fsynced and renamed into place, so a shard is
either whole or absent; its ``meta.json`` holds each array's sha256 and the index holds each
``meta.json``'s sha256. A killed collection loses at most the shards being written; a resumed one
checks the finished shards and collects the rest. Episode ``i`` is reset with seed ``seed + i``,
so the same settings give byte-identical shards whatever the number of workers.

``config`` (what defines a collection) and ``store`` (the format, its checks and the
``DemoDataset`` loader) import neither the simulator nor torch; ``collect`` is the collector.
"""
