"""Plant models (ROS-free).  ``make_plant(name, **params)`` builds one by its fixed name."""
from .ball_beam import BallBeam
from .base import Contact, JointMap, Plant
from .cart_pole import CartPole
from .seesaw_lagrange import SeesawLagrange
from .seesaw_paper import SeesawPaper
from .tora import Tora

PLANTS = {cls.name: cls for cls in (SeesawLagrange, SeesawPaper, CartPole, BallBeam, Tora)}


def make_plant(name: str, **params: float) -> Plant:
    """Plant by fixed name (``seesaw_lagrange``, ``seesaw_paper``, ``cart_pole``, ``ball_beam``, ``tora``)."""
    try:
        cls = PLANTS[name]
    except KeyError:
        raise ValueError(f'unknown plant {name!r}; choose one of {sorted(PLANTS)}') from None
    return cls(**params)


__all__ = ['PLANTS', 'make_plant', 'Plant', 'JointMap', 'Contact',
           'SeesawLagrange', 'SeesawPaper', 'CartPole', 'BallBeam', 'Tora']
