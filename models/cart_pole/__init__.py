"""An inverted pendulum on a cart: equations of motion derived from its Lagrangian, a balancing
state-feedback controller built from library blocks, and experiments (installed as
``toolkit.models.cart_pole``, registered as the model package ``cart_pole``)."""
