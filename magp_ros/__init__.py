"""magp_ros: metric 3D geometry for ROS 2 robots from their cameras.

A small multi-view transformer (MAGP) turns synchronised images from one or
more cameras (plus whatever intrinsics, poses and sparse depth are known) into
metric depth, camera poses, world points and per-view geometry tokens.

Entry points: ``magp_node`` (live ROS 2 node), ``magp_replay`` (bag in, bag
out), ``magp_train``, ``magp_eval``.  From Python, use
:class:`magp_ros.Reconstructor` (numpy in, numpy out, no ROS).

``Reconstructor`` is imported lazily so that ``import magp_ros`` stays cheap
and does not pull in torch for code that only needs the adapters or the
synchroniser.
"""

__version__ = '0.1.0'

__all__ = ['Reconstructor', '__version__']


def __getattr__(name):
    if name == 'Reconstructor':
        from magp_ros.engine.reconstructor import Reconstructor
        # Cache it so later lookups skip this hook.
        globals()['Reconstructor'] = Reconstructor
        return Reconstructor
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def __dir__():
    return sorted(set(globals()) | {'Reconstructor'})
