"""An inverted pendulum on a cart: equations of motion derived from its Lagrangian, a balancing
state-feedback controller built from library blocks, and experiments (installed as
``toolkit.models.cart_pole``, registered as the model package ``cart_pole``).

It is the template of a model package: copy this folder, replace ``cart_pole`` by your
package's name in its files (the package, model and experiment names), and beside the folder
write a ``pyproject.toml`` that registers it in the toolkit's entry-point group::

    [project.entry-points."toolkit.model_packages"]
    my_pendulum = "my_pendulum.package:package"

(with the ``experiments/*.toml`` files as package data). The modules import each other
relatively and the toolkit through its library, so the copy depends on nothing here;
``tests/test_template.py`` installs such a copy and runs the commands on it.
"""
