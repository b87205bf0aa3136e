"""Setup script of the secondary_path_id package (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'secondary_path_id'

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
        "Online secondary-path identification for Gearbox AVC, "
        "with the energy-weighted probe (Eq. 19)."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['identifier_node = secondary_path_id.identifier_node:main'],
    },
)
