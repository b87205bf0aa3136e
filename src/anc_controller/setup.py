"""Setup script of the anc_controller package (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'anc_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/launch', glob('launch/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Gearbox AVC developers',
    maintainer_email='avc@example.org',
    description=(
        "Adaptive controllers for Gearbox AVC: the modified FxLMS "
        "with Q(z), standard FxLMS and the Eriksson baseline."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['controller_node = anc_controller.controller_node:main'],
    },
)
