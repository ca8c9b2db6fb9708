"""ament_python package definition (ros2/demos demo_nodes_py layout)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'mesh_mcl_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['assets/*', 'assets/**/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.rviz')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='mesh_mcl_ros developers',
    maintainer_email='mesh-mcl@example.com',
    description='Transformer-based Monte Carlo localization in building meshes.',
    license='BSD-3-Clause',
    python_requires='>=3.12',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'mesh-mcl = mesh_mcl_ros.cli:main',
            'localizer = mesh_mcl_ros.ros.localizer_node:main',
            'replay = mesh_mcl_ros.ros.replay:main',
        ],
    },
)
