"""Setup script of the actuator_driver package (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'actuator_driver'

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
        "Safe actuator drive for Gearbox AVC: probe "
        "summing, limits, watchdog, GMA model, hardware bridge."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['driver_node = actuator_driver.driver_node:main',
                            'bridge_node = actuator_driver.bridge_node:main'],
    },
)
