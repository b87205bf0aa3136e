"""Setup script of the gear_plant_sim package (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'gear_plant_sim'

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
        "Simulated plants for Gearbox AVC: the NASA-GRC gearbox "
        "model and the paper's FIR benchmark (Eq. 18)."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['plant_node = gear_plant_sim.plant_node:main'],
    },
)
